"""GCBF+ behind a hand-designed shield: the learned controller proposes, cbf-qp's barrier
rows dispose.

Among obstacles the learned double-integrator controller stops agents whose way is open:
in GCBF+'s goal-reaching test, an agent 0.24 m from its goal and 0.15 m from an obstacle,
its straight path to the goal moving away from the obstacle and no other agent within 1.3 m,
stood still for 600 steps, because the policy's output cancelled the nominal action
(bench/notes/2026-12-24-gcbf-shield.md). So where the learned action is shorter than
`stall_share` of the nominal one (by default: shorter than it), and the agent is not at its
goal, the nominal action stands in for it. The nominal action is blind to others, and
switching controllers from step to step breaks both one's and the other's invariance (tried
without a shield: agents were pushed inside obstacles), so every agent's action then passes
cbf-qp's filter (CbfQpController.filter): the hand-designed barriers to neighbours and LiDAR
hits, whichever of the two actions it started from.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax.numpy as jnp
from jax import Array

from mastl_cli.control.cbf_qp import CbfQpController
from mastl_cli.control.detour import for_rollouts
from mastl_cli.envs import EnvState, WorldParams
from mastl_cli.envs.geometry import safe_norm


@dataclass(frozen=True)
class ShieldConfig:
    # the learned action counts as stalled below this share of the nominal action's length.
    # Tried 0.25, 0.5 and 1 on the paper's tables with 8 obstacles (GNN-ODE, 10 seeds): mean
    # success 90.8 / 92.6 / 94.3 % (di) and 96.3 / 95.7 / 97.3 % (dubins), safety >= 98.8 %
    # throughout (bench/notes/2026-12-24-gcbf-shield.md)
    stall_share: float = 1.0
    goal_tolerance: float = 0.1  # metres (2 agent radii): an agent this near its goal is there


def stalled_by_policy(actions: Array, nominal: Array, state: EnvState,
                      config: ShieldConfig) -> Array:
    """[N] bool: away from its goal, and the learned action [N, A] is shorter than
    config.stall_share of the nominal one [N, A]."""
    away = safe_norm(state.goals - state.agents[:, :2]) > config.goal_tolerance
    return away & (safe_norm(actions) < config.stall_share * safe_norm(nominal))


@dataclass(frozen=True)
class ShieldedController:
    """`learned` (weights passed to it), the nominal action where it stalls, through
    `shield`'s filter; same interface."""

    learned: Callable
    shield: CbfQpController
    config: ShieldConfig = ShieldConfig()
    name: str = "gcbf+shield"

    @property
    def env(self):
        return self.learned.env

    def for_rollouts(self, episode_axis: str | None) -> ShieldedController:
        return ShieldedController(for_rollouts(self.learned, episode_axis), self.shield,
                                  self.config, self.name)

    def __call__(self, weights, state: EnvState, params: WorldParams) -> Array:
        actions = self.learned(weights, state, params)
        nominal = self.env.u_ref(state, params)
        stalled = stalled_by_policy(actions, nominal, state, self.config)
        return self.shield.filter(jnp.where(stalled[:, None], nominal, actions), state,
                                  params)


__all__ = ["ShieldConfig", "ShieldedController", "stalled_by_policy"]
