"""What a plan is worth before any robot moves: its exact robustness on the spec, its length,
and how much of it leaves the workspace."""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from mastl_cli.dsl.spec import Spec
from mastl_cli.stl import compile_agents

# A waypoint counts as outside the workspace beyond the area grown by this much (m): a car
# may swing a little past the border, but not leave the arena.
OUTSIDE_MARGIN = 0.5


def outside_edges(area_size: float) -> tuple[float, float]:
    """(low, high) on both axes: a waypoint beyond either counts as outside the workspace."""
    return -OUTSIDE_MARGIN, area_size + OUTSIDE_MARGIN


class PlanMeasures(NamedTuple):
    robustness: np.ndarray  # [..., N]: exact robustness of each agent's waypoints
    length_m: np.ndarray  # [..., N]: the waypoint path's length
    agent_outside_rate: np.ndarray  # [..., N]: share of its waypoints outside the grown area

    @property
    def outside_rate(self) -> np.ndarray:
        """[...]: share of all waypoints outside the grown area."""
        return np.mean(self.agent_outside_rate, axis=-1)

    @property
    def satisfied_rate(self) -> np.ndarray:
        """[...]: share of agents whose waypoints satisfy the spec (robustness > 0)."""
        return np.mean(self.robustness > 0, axis=-1)


def plan_measures(spec: Spec, waypoints, area_size: float,
                  agent_specs: tuple[str, ...] | None = None) -> PlanMeasures:
    """Measures of waypoints [..., N, T+1, 2] (spec time t = waypoint t) on the spec's own
    regions (a MILP plans with a margin on them; this is the margin it got), each agent's on
    its own named spec where `agent_specs` [N] names them (a file with named specs)."""
    waypoints = np.asarray(waypoints, np.float32)
    compiled = compile_agents(spec, agent_specs)
    robustness = np.asarray(jax.jit(compiled.robustness)(waypoints), np.float64)
    steps = np.diff(waypoints.astype(np.float64), axis=-2)
    length = np.sum(np.linalg.norm(steps, axis=-1), axis=-1)
    low, high = outside_edges(area_size)
    outside = np.any((waypoints < low) | (waypoints > high), axis=-1)  # [..., N, T+1]
    return PlanMeasures(robustness, length, np.mean(outside, axis=-1))


__all__ = ["OUTSIDE_MARGIN", "PlanMeasures", "outside_edges", "plan_measures"]
