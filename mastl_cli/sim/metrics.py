"""The paper's metrics, each over (episode, agent) pairs.

finish:  all T+1 waypoints reached within T_h, and the spec's exact robustness of the agent's
         positions at those reach steps (spec time t = waypoint t) is >= 0;
safety:  never closer than 2r to another agent nor than r to an obstacle before finishing
         (or up to T_h for an agent that never finishes);
success: both;
ttr:     the step at which the last waypoint was reached, over successful agents only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from mastl_cli.sim.closed_loop import FollowerState
from mastl_cli.stl import CompiledSpec


class AgentOutcome(NamedTuple):
    """Per (episode, agent), shapes [..., N]."""

    finished: Array  # bool
    safe: Array  # bool
    success: Array  # bool
    reach_step: Array  # int: step the last waypoint was reached, -1 if never
    robustness: Array  # exact robustness of the reach-time positions (-inf if unreached)


def agent_outcomes(final: FollowerState, spec: CompiledSpec) -> AgentOutcome:
    reached_all = final.reach_step[..., -1] >= 0
    robustness = spec.robustness(final.reach_position)
    robustness = jnp.where(reached_all, robustness, -jnp.inf)
    finished = reached_all & (robustness >= 0)
    safe = ~final.unsafe
    return AgentOutcome(finished, safe, finished & safe, final.reach_step[..., -1], robustness)


class Summary(NamedTuple):
    finish_rate: float
    safety_rate: float
    success_rate: float
    ttr: float | None  # mean over successful (episode, agent) pairs; None if there are none
    pairs: int

    def as_dict(self) -> dict:
        return {"finish_rate": self.finish_rate, "safety_rate": self.safety_rate,
                "success_rate": self.success_rate, "ttr": self.ttr, "pairs": self.pairs}


def summarize(outcome: AgentOutcome) -> Summary:
    finished, safe, success = (np.asarray(a, bool) for a in outcome[:3])
    reach_step = np.asarray(outcome.reach_step)
    pairs = finished.size
    ttr = float(reach_step[success].mean()) if success.any() else None
    return Summary(float(finished.mean()), float(safe.mean()), float(success.mean()),
                   None if ttr is None or math.isnan(ttr) else ttr, int(pairs))
