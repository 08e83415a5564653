"""Detours around obstacles: a memoryless goal rewrite in front of a safe controller.

A safety filter (learned or hand-designed) stops an agent whose goal lies straight behind an
obstacle: its reference pushes into the obstacle and the barrier cancels the push, a local
minimum none of our controllers escapes (in the GCBF+ goal-reaching test, 16 of the 18 agents
of 160 that never reached their goal sat still about 0.22 m in front of an obstacle).

The rewrite looks along the straight path to the goal, up to the sensing radius: where it comes
closer than `clearance` to an obstacle, the agent heads instead for a point one look-ahead away
in the first direction, turning left in fixed steps, whose path is clear. Always turning the
same way makes the agent follow the obstacle's boundary until the straight path opens (the
"bug" rule of motion planning). Only obstacles are considered; agents block each other only
for a while. Without obstacles in sight the goals pass through unchanged, and the controller
underneath still decides every action, so its safety is what it was.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs import EnvState, WorldParams
from mastl_cli.envs.geometry import safe_norm
from mastl_cli.envs.obstacles import signed_distance_to_obstacles


@dataclass(frozen=True)
class DetourConfig:
    # metres between the path's centre line and any obstacle: the learned controllers stop
    # about 0.22 m short of an obstacle ahead, so a path closer than that is not open to them
    # (0.1 / 0.15 / 0.2 / 0.25 / 0.3 tried on held-out seeds; 0.2 best over DI and Dubins)
    clearance: float = 0.2
    turns_deg: tuple[float, ...] = (30.0, 60.0, 90.0, 120.0, 150.0)  # tried in order, leftward
    samples: int = 8  # points checked along each path
    # obstacles checked per agent, the nearest: a path point lies within the sensing radius,
    # so only obstacles within sensing radius + clearance (0.7 m) of the agent can block it;
    # more than 8 of them that near would be a dense maze. Checking all M costs O(N M) per
    # step, 6x the rest of the closed loop at N = 512.
    nearby_obstacles: int = 8


def detour_goals(state: EnvState, params: WorldParams,
                 config: DetourConfig = DetourConfig()) -> Array:
    """Goals [N, 2]: each agent's own where its straight path is clear (or no turn is), else a
    sub-goal one look-ahead (the sensing radius, or the goal's distance if nearer) away along
    the first clear turn."""
    position = state.agents[:, :2]
    to_goal = state.goals - position
    distance = safe_norm(to_goal)
    reach = jnp.minimum(distance, params.sensing_radius)
    ahead = to_goal / jnp.maximum(distance, 1e-9)[:, None]
    angles = jnp.radians(jnp.asarray((0.0, *config.turns_deg), position.dtype))
    cos, sin = jnp.cos(angles)[None, :], jnp.sin(angles)[None, :]
    directions = jnp.stack([cos * ahead[:, :1] - sin * ahead[:, 1:],
                            sin * ahead[:, :1] + cos * ahead[:, 1:]], axis=-1)  # [N, K, 2]
    fractions = jnp.arange(1, config.samples + 1, dtype=position.dtype) / config.samples
    points = (position[:, None, None, :] + (reach[:, None, None, None] * fractions[None, None, :,
              None]) * directions[:, :, None, :])  # [N, K, S, 2]
    flat = points.reshape(points.shape[0], -1, 2)  # [N, K S, 2]
    obstacles = state.obstacles
    if obstacles.centers.shape[0] > config.nearby_obstacles:
        _, nearest_ids = jax.lax.top_k(-signed_distance_to_obstacles(position, obstacles),
                                       config.nearby_obstacles)  # [N, nearby]
        gaps = jax.vmap(signed_distance_to_obstacles)(
            flat, jax.tree.map(lambda leaf: leaf[nearest_ids], obstacles))
    else:
        gaps = signed_distance_to_obstacles(flat.reshape(-1, 2), obstacles).reshape(
            *flat.shape[:2], -1)
    nearest = jnp.min(gaps, axis=-1, initial=jnp.inf).reshape(points.shape[:3])
    clear = jnp.min(nearest, axis=-1) > config.clearance  # [N, K]
    first_clear = jnp.argmax(clear, axis=-1)
    turn = ~clear[:, 0] & jnp.any(clear, axis=-1)
    chosen = jnp.take_along_axis(directions, first_clear[:, None, None], axis=1)[:, 0]
    sub_goal = position + reach[:, None] * chosen
    return jnp.where(turn[:, None], sub_goal, state.goals)


@dataclass(frozen=True)
class Detouring:
    """A controller that steers `inner` to detour_goals; same interface, same name."""

    inner: Callable
    config: DetourConfig = DetourConfig()

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def env(self):
        return self.inner.env

    def __call__(self, weights, state: EnvState, params: WorldParams) -> Array:
        goals = detour_goals(state, params, self.config)
        return self.inner(weights, state._replace(goals=goals), params)


__all__ = ["DetourConfig", "Detouring", "detour_goals"]
