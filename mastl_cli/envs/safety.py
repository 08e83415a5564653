"""Distances for the safety metrics: an agent is unsafe when it touches another or an obstacle."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from mastl_cli.envs.neighbours import nearest_neighbours
from mastl_cli.envs.obstacle_grid import nearby_obstacles
from mastl_cli.envs.obstacles import signed_distance_to_listed, signed_distance_to_obstacles
from mastl_cli.envs.world import EnvState, WorldParams


def min_agent_distance(state: EnvState, params: WorldParams) -> Array:
    """[N] centre distance from each agent to its nearest other agent where it is below
    `params.sensing_radius`, inf otherwise (found by the graph's neighbour search, linear in N
    for large teams; safety only asks whether it is below 2r)."""
    # on the graph's grid (search_cell_radius), so that under jit XLA gathers the candidates
    # and their distances once for both
    nearest = nearest_neighbours(state.agents[:, :2], params.sensing_radius, 1,
                                 params.area_size, cell_radius=params.search_cell_radius)
    return nearest.distances[:, 0]


def min_obstacle_distance(state: EnvState) -> Array:
    """[N] distance from each agent's centre to the nearest obstacle, <= 0 inside one (inf if
    there are none). With an obstacle grid only the obstacles listed near the agent count: the
    value is exact wherever the nearest obstacle is within a cell side (>= the sensing
    radius) and at least that far otherwise (inf where none is listed)."""
    positions = state.agents[:, :2]
    grid = state.obstacle_grid
    if grid is None:
        distances = signed_distance_to_obstacles(positions, state.obstacles)
        return jnp.min(distances, axis=-1, initial=jnp.inf)
    indices, mask = nearby_obstacles(grid, positions, state.obstacles.centers.shape[0])
    distances = signed_distance_to_listed(positions[:, None], state.obstacles, indices)[:, 0]
    return jnp.min(distances, axis=-1, initial=jnp.inf, where=mask)


def is_unsafe(state: EnvState, params: WorldParams) -> Array:
    """[N] bool: the agent's disc overlaps another agent's (centres < 2r apart) or an obstacle."""
    # Searching only within 2r makes the cells small, so crowds rarely fill them.
    touching = nearest_neighbours(state.agents[:, :2], 2 * params.agent_radius, 1,
                                  params.area_size).mask[:, 0]
    return touching | (min_obstacle_distance(state) < params.agent_radius)
