"""Closed-loop simulation: waypoint following, rollouts, the paper's metrics."""

from mastl_cli.sim.closed_loop import (
                                       FINISHED_AGENTS,
                                       FollowConfig,
                                       FollowerState,
                                       Rollout,
                                       StepRecord,
                                       follow_batch,
                                       follow_step,
                                       simulate,
                                       start_following,
)
from mastl_cli.sim.metrics import AgentOutcome, Summary, agent_outcomes, summarize

__all__ = ["AgentOutcome", "FINISHED_AGENTS", "FollowConfig", "FollowerState", "Rollout",
           "StepRecord", "Summary", "agent_outcomes", "follow_batch", "follow_step", "simulate",
           "start_following", "summarize"]
