"""What every environment shares: world parameters, the state, and sampling a fresh episode."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs.obstacle_grid import ObstacleGrid
from mastl_cli.envs.obstacles import Obstacles, sample_obstacles, signed_distance_to_obstacles
from mastl_cli.errors import MastlError

# Bounds the rejection loop so a vmapped reset can never hang; with the room check in
# `sample_env_state` a point is accepted after a handful of draws, far below this.
MAX_DRAWS_PER_POINT = 10_000

# metres of gap to another agent's disc below which that agent blocks a stalled learned agent's
# path (control.detour's agent_clearance; picked from 0.05-0.2 m on the crowd test, bench/notes)
DETOUR_AGENT_CLEARANCE = 0.1

# How goals are drawn: "random" uniformly over the area (GCBF+'s test); "regions" uniformly in
# one of the paper's four 1 m boxes, the box drawn uniformly, so that agents crowd them.
GOAL_MODES = ("random", "regions")
GOAL_REGION_CENTRES = ((0.0, 0.0), (2.0, 2.0), (2.0, 0.0), (0.0, 2.0))
GOAL_REGION_SIDE = 1.0


class EnvConfigError(MastlError):
    """Environment settings that cannot work: unknown env name, bad parameter, too many agents."""


@dataclass(frozen=True)
class WorldParams:
    """Settings shared by all environments; each env's params class extends these.

    Params are static (hashable, no array leaves): pass them to jitted functions as ordinary
    arguments; a change of value recompiles.
    """

    dt: float = 0.03
    agent_radius: float = 0.05
    sensing_radius: float = 0.5
    area_size: float = 4.0
    n_obstacles: int = 0
    obstacle_side_range: tuple[float, float] = (0.1, 0.6)
    n_rays: int = 32
    max_neighbours: int = 8

    def __post_init__(self):
        positive = {"dt": self.dt, "agent_radius": self.agent_radius,
                    "sensing_radius": self.sensing_radius, "area_size": self.area_size,
                    "n_rays": self.n_rays, "max_neighbours": self.max_neighbours}
        for name, value in positive.items():
            if not value > 0:
                raise EnvConfigError(f"{name} must be positive, got {value}.")
        if self.n_obstacles < 0:
            raise EnvConfigError(f"n_obstacles must be 0 or more, got {self.n_obstacles}.")
        low, high = self.obstacle_side_range
        if not 0 < low <= high:
            raise EnvConfigError(
                "obstacle_side_range must satisfy 0 < low <= high, "
                f"got {self.obstacle_side_range}.")

    @property
    def search_cell_radius(self) -> float:
        """Least cell side of the agents' neighbour search (envs.neighbours): the graph needs
        the sensing radius, the detour's check of a stalled agent's path (control.detour)
        agents within sensing radius + 2r + DETOUR_AGENT_CLEARANCE. With one cell size the
        graph, the safety check and the detour share one search."""
        return self.sensing_radius + 2 * self.agent_radius + DETOUR_AGENT_CLEARANCE

    @property
    def start_separation(self) -> float:
        """Minimum gap between start positions (and between goals), and from start positions
        (and goals) to every obstacle: 4 agent radii, as in GCBF+."""
        return 4 * self.agent_radius

    @property
    def max_agents(self) -> int:
        """Largest team we place at random: points start_separation apart are discs of radius
        start_separation / 2 that do not overlap; random sequential placement jams near 55 %
        coverage, and at 30 % a draw is still accepted within a few tries (area 4: 152)."""
        return int(0.3 * self.area_size**2 / (math.pi * (self.start_separation / 2) ** 2))

    @property
    def max_agents_in_regions(self) -> int:
        """Largest team whose goals we place in the goal regions: a goal centre may lie anywhere
        in its box, so a box offers (side + start_separation)^2 to the discs, and with the box
        redrawn on each draw the four fill alike; at 40 % coverage a draw is still accepted
        within a few tries (73 agents)."""
        room = len(GOAL_REGION_CENTRES) * (GOAL_REGION_SIDE + self.start_separation) ** 2
        return int(0.4 * room / (math.pi * (self.start_separation / 2) ** 2))


class EnvState(NamedTuple):
    agents: Array  # [N, state_dim]; columns 0 and 1 are the position
    goals: Array  # [N, 2] goal positions
    obstacles: Obstacles
    # the obstacles binned once per episode (envs.obstacle_grid.attach_obstacle_grid); None:
    # every agent tests every obstacle
    obstacle_grid: ObstacleGrid | None = None


def sample_env_state(key: Array, params: WorldParams, n_agents: int, state_dim: int,
                     obstacles: Obstacles | None = None, goals: str = "random") -> EnvState:
    """A fresh episode: obstacles (sampled unless given), agents at rest on start positions, goals.

    Starts are at least `start_separation` apart from each other, goals likewise, and both are at
    least `start_separation` from every obstacle. Starts lie inside [0, area_size]^2; goals too
    with `goals="random"`, or in the goal regions with `goals="regions"` (GOAL_MODES). A start
    may sit near another agent's goal. `n_agents`, `state_dim` and `goals` must be static under
    jit.
    """
    if goals not in GOAL_MODES:
        raise EnvConfigError(f"goals must be one of {', '.join(GOAL_MODES)}, got {goals!r}.")
    if n_agents < 1:
        raise EnvConfigError(f"n_agents must be at least 1, got {n_agents}.")
    if n_agents > params.max_agents:
        raise EnvConfigError(
            f"{n_agents} agents do not fit {params.start_separation:g} apart in a "
            f"{params.area_size:g} x {params.area_size:g} area; use at most {params.max_agents} "
            f"agents or a larger area_size.")
    if goals == "regions" and n_agents > params.max_agents_in_regions:
        raise EnvConfigError(
            f"{n_agents} goals do not fit {params.start_separation:g} apart in the "
            f"{len(GOAL_REGION_CENTRES)} goal regions; use at most "
            f"{params.max_agents_in_regions} agents with goals in regions.")
    obstacle_key, start_key, goal_key = jax.random.split(key, 3)
    if obstacles is None:
        obstacles = sample_obstacles(obstacle_key, params.n_obstacles, params.area_size,
                                     params.obstacle_side_range)
    starts = _sample_spread_points(start_key, n_agents, params, obstacles, _uniform_in_area)
    goal_draw = _uniform_in_area if goals == "random" else _uniform_in_a_region
    goal_positions = _sample_spread_points(goal_key, n_agents, params, obstacles, goal_draw)
    rest = jnp.zeros((n_agents, state_dim - 2), dtype=starts.dtype)
    return EnvState(agents=jnp.concatenate([starts, rest], axis=1), goals=goal_positions,
                    obstacles=obstacles)


def _uniform_in_area(key: Array, params: WorldParams) -> Array:
    return jax.random.uniform(key, (2,), minval=0.0, maxval=params.area_size)


def _uniform_in_a_region(key: Array, params: WorldParams) -> Array:
    box_key, point_key = jax.random.split(key)
    centre = jnp.asarray(GOAL_REGION_CENTRES)[
        jax.random.randint(box_key, (), 0, len(GOAL_REGION_CENTRES))]
    half = GOAL_REGION_SIDE / 2
    return centre + jax.random.uniform(point_key, (2,), minval=-half, maxval=half)


# jitted so that eager resets (one per evaluation cell, training batch or test) compile the
# placement loops once per shape and world: eagerly, each call traced and compiled them again
@partial(jax.jit, static_argnums=(1, 2, 4))
def _sample_spread_points(key: Array, n_points: int, params: WorldParams,
                          obstacles: Obstacles,
                          draw_point: Callable[[Array, WorldParams], Array]) -> Array:
    """Random sequential placement: point i is redrawn (all of it, region included) until it is
    far from points 0..i-1 and from the obstacles (if MAX_DRAWS_PER_POINT runs out, the last
    draw is kept)."""
    min_gap = params.start_separation
    slots = jnp.arange(n_points)

    def acceptable(candidate: Array, points: Array, n_placed: Array) -> Array:
        gaps_sq = jnp.sum((points - candidate) ** 2, axis=-1)
        far_from_points = jnp.all((slots >= n_placed) | (gaps_sq >= min_gap**2))
        obstacle_gaps = signed_distance_to_obstacles(candidate[None, :], obstacles)[0]
        return far_from_points & jnp.all(obstacle_gaps >= min_gap)

    def place(index: Array, points: Array) -> Array:
        def draw(loop):
            _, draws, draw_key = loop
            draw_key, point_key = jax.random.split(draw_key)
            return draw_point(point_key, params), draws + 1, draw_key

        def rejected(loop):
            candidate, draws, _ = loop
            return (draws < MAX_DRAWS_PER_POINT) & ~acceptable(candidate, points, index)

        first = draw((jnp.zeros(2), jnp.int32(0), jax.random.fold_in(key, index)))
        candidate, _, _ = jax.lax.while_loop(rejected, draw, first)
        return points.at[index].set(candidate)

    return jax.lax.fori_loop(0, n_points, place, jnp.zeros((n_points, 2)))
