"""mastl: safe multi-agent control from Signal Temporal Logic specifications."""

__version__ = "0.1.0"
