"""STL robustness in JAX: exact (rtamt's discrete-time semantics) and smooth."""

from mastl_cli.stl.robustness import (
                                      BIG,
                                      SMOOTH_OPERATORS,
                                      CompiledSpec,
                                      CompiledTeam,
                                      compile_agents,
                                      compile_spec,
                                      smooth_error_bound,
)

__all__ = ["BIG", "SMOOTH_OPERATORS", "CompiledSpec", "CompiledTeam", "compile_agents",
           "compile_spec", "smooth_error_bound"]
