"""Ctrl-C and SIGTERM as a request to stop: long work polls it, saves, and returns."""

from __future__ import annotations

import contextlib
import signal
from typing import Callable, Iterator


@contextlib.contextmanager
def stop_on_signals() -> Iterator[Callable[[], bool]]:
    requested = False

    def request(signum, frame):
        nonlocal requested
        if requested:  # a second Ctrl-C means now
            raise KeyboardInterrupt
        requested = True

    previous = {sig: signal.signal(sig, request) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield lambda: requested
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
