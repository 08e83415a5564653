"""Distances for the safety metrics: an agent is unsafe when it touches another or an obstacle."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from mastl_cli.envs.obstacles import signed_distance_to_obstacles
from mastl_cli.envs.world import EnvState, WorldParams


def min_agent_distance(state: EnvState) -> Array:
    """[N] centre distance from each agent to its nearest other agent (inf for a lone agent).
    Uses all N^2 pairs."""
    positions = state.agents[:, :2]
    gaps_sq = jnp.sum((positions[None, :, :] - positions[:, None, :]) ** 2, axis=-1)
    gaps_sq = jnp.where(jnp.eye(positions.shape[0], dtype=bool), jnp.inf, gaps_sq)
    return jnp.sqrt(jnp.min(gaps_sq, axis=-1))


def min_obstacle_distance(state: EnvState) -> Array:
    """[N] distance from each agent's centre to the nearest obstacle, <= 0 inside one (inf if
    there are none)."""
    distances = signed_distance_to_obstacles(state.agents[:, :2], state.obstacles)
    return jnp.min(distances, axis=-1, initial=jnp.inf)


def is_unsafe(state: EnvState, params: WorldParams) -> Array:
    """[N] bool: the agent's disc overlaps another agent's (centres < 2r apart) or an obstacle."""
    return ((min_agent_distance(state) < 2 * params.agent_radius)
            | (min_obstacle_distance(state) < params.agent_radius))
