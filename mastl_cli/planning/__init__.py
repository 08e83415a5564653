"""Planners: waypoints for every agent from a checked spec."""

from mastl_cli.planning.milp import (AgentSolution, MilpConfig, MilpEncoding, MilpError,
                                     MilpPlan, MilpUnsupported, encode_spec, plan_milp,
                                     plan_milp_shared, solve_agent)

__all__ = ["AgentSolution", "MilpConfig", "MilpEncoding", "MilpError", "MilpPlan",
           "MilpUnsupported", "encode_spec", "plan_milp", "plan_milp_shared", "solve_agent"]
