"""Detours around obstacles: a memoryless goal rewrite in front of a safe controller.

A safety filter (learned or hand-designed) stops an agent whose goal lies straight behind an
obstacle: its reference pushes into the obstacle and the barrier cancels the push, a local
minimum none of our controllers escapes (in the GCBF+ goal-reaching test, 16 of the 18 agents
of 160 that never reached their goal sat still about 0.22 m in front of an obstacle).

The rewrite looks along a stalled agent's straight path to the goal, up to the sensing
radius: where it comes closer than `clearance` to an obstacle, the agent heads instead for a
point one look-ahead away in the first direction, turning left in fixed steps, whose path is
clear. Always turning the
same way makes the agent follow the obstacle's boundary until the straight path opens (the
"bug" rule of motion planning). Only obstacles are considered; agents block each other only
for a while. Without obstacles in sight the goals pass through unchanged, and the controller
underneath still decides every action, so its safety is what it was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs import EnvState, WorldParams
from mastl_cli.envs.geometry import dot, safe_norm, squared_norm
from mastl_cli.envs.neighbours import nearest_neighbours
from mastl_cli.envs.obstacle_grid import (
    REACH_MARGIN,
    first_cells,
    nearby_obstacles,
    obstacles_in_reach,
)
from mastl_cli.envs.obstacles import (
    obstacle_corners,
    signed_distance_to_listed,
    signed_distance_to_obstacles,
)

_SAMPLING_SLACK = 0.01  # metres: a path along a wall samples it at slightly varying distances


@dataclass(frozen=True)
class DetourConfig:
    # metres between the path's centre line and any obstacle: the learned controllers stop
    # about 0.22 m short of an obstacle ahead, so a path closer than that is not open to them
    # (picked from 0.1-0.3 m by a screen on seeds 100-139 that, it turned out, wrapped the
    # detour twice; not re-screened, see bench/RESULTS.md)
    clearance: float = 0.2
    turns_deg: tuple[float, ...] = (30.0, 60.0, 90.0, 120.0, 150.0)  # tried in order, leftward
    samples: int = 8  # points checked along each path
    # detour only agents slower than this (m/s), or nearer an obstacle than `clearance` and
    # approaching their goal slower than this (sliding along it): a moving agent gets past by
    # itself, and turning it anyway lengthened DI paths (finish at N = 32: 0.82 without a
    # detour, 0.73 detouring every agent, 0.75 gated). Gating on speed alone made an agent
    # sliding along a wall lose its detour and swing back. None: every agent. For an env
    # without a velocity in its state (the single integrator) Detouring passes the velocity
    # its controller's action would give; detour_goals without one treats every agent as
    # stalled.
    stall_speed: float | None = 0.05
    # obstacles checked per agent, the nearest: a path point lies within the sensing radius,
    # so only obstacles within sensing radius + clearance (0.7 m) of the agent can block it;
    # more than 8 of them that near would be a dense maze. Ranking all M costs O(N M) per
    # step, 6x the rest of the closed loop at N = 512; with an obstacle grid only the
    # obstacles it lists within that reach of the agent are ranked.
    nearby_obstacles: int = 8
    # metres between the path's centre line and another agent's disc (centre distance - 2r)
    # below which that agent blocks the path; None: only obstacles block (agents block each
    # other only for a while, unless a crowd stands still: see bench/notes)
    agent_clearance: float | None = None
    nearby_agents: int = 8  # the nearest agents checked, within reach of the path
    # metres: for the straight path, the agent's own gap is rounded down to a multiple of this
    # before it caps the allowed gap. Followed exactly, the cap moves with every centimetre the
    # agent moves: 2 cm along a turn, nearer the obstacle, the straight path passed, and the
    # step back to the goal blocked it again, a two-step cycle (si loop N = 8: 7 of 11
    # unfinished agents). Rounded, the GNN-ODE Obs Y tables went si 91.0 -> 91.8 %, di 94.3 ->
    # 94.7, dubins 97.3 -> 97.3 (bench/notes/2026-12-24-detour-memory.md). The turns keep the
    # exact cap. None: no rounding.
    straight_gap_step: float | None = 0.05


def _nearest_agent_gaps(position: Array, points: Array, params: WorldParams,
                        config: DetourConfig) -> tuple[Array, Array]:
    """(gap [N, P] of each path point to the nearest other agent's disc, gap [N] of each agent
    itself), over its `nearby_agents` nearest within the sensing radius plus 2r + clearance."""
    reach = params.sensing_radius + 2 * params.agent_radius + config.agent_clearance
    nearest = nearest_neighbours(position, reach, config.nearby_agents, params.area_size,
                                 cell_radius=params.search_cell_radius)
    others = position[nearest.indices]  # [N, k, 2]
    # the nearest neighbour by squared distance, one square root per point: sqrt is monotone,
    # so this equals the minimum of the k norms, at an eighth of the square roots
    gaps_sq = squared_norm(points[:, :, None, :] - others[:, None, :, :])
    nearest_sq = jnp.min(jnp.where(nearest.mask[:, None, :], gaps_sq, jnp.inf), axis=-1)
    own = jnp.where(nearest.mask, nearest.distances - 2 * params.agent_radius, jnp.inf)
    return jnp.sqrt(nearest_sq) - 2 * params.agent_radius, jnp.min(own, axis=-1)


def detour_goals(state: EnvState, params: WorldParams,
                 config: DetourConfig = DetourConfig(), velocity: Array | None = None,
                 obstacles_always: bool = False) -> Array:
    """Goals [N, 2]: each agent's own where its straight path is clear, no turn is, or (by
    `velocity` [N, 2]) it is neither stalled nor sliding along an obstacle (see stall_speed);
    else a sub-goal one look-ahead (the sensing radius, or the goal's distance if nearer)
    away along the first clear turn. With `obstacles_always`, an agent whose straight path an
    obstacle blocks is turned whatever its velocity, and the velocity gates only the turns
    that other agents cause: for a velocity read from this step's action, not from momentum.
    Gating the obstacles' turns by it too cost the single integrator 0.916 -> 0.823 at the
    GCBF+ paper's scale (N = 128) and 0.985 -> 0.960 in its goal-reaching test
    (bench/notes/2026-12-24-si-crowd-jams.md)."""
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
    grid = state.obstacle_grid
    if grid is not None:
        n_obstacles = obstacles.centers.shape[0]
        if config.clearance <= REACH_MARGIN:
            # each obstacle within the look-ahead plus the clearance, once
            indices, listed = obstacles_in_reach(grid, position, n_obstacles)
        else:
            # the obstacles the grid lists near each agent, each once, in a block of cells
            # wide enough for every one that can block
            cell_side = params.area_size / grid.cell_obstacles.shape[0]
            reach_cells = math.ceil((params.sensing_radius + config.clearance) / cell_side)
            indices, listed = nearby_obstacles(grid, position, n_obstacles,
                                               first_cells(grid, obstacle_corners(obstacles)),
                                               reach_cells)
        own_gap = signed_distance_to_listed(position[:, None], obstacles, indices)[:, 0]
        own_gap = jnp.where(listed, own_gap, jnp.inf)  # [N, K]
    else:
        indices = None
        own_gap = signed_distance_to_obstacles(position, obstacles)  # [N, M]
    if own_gap.shape[1] > config.nearby_obstacles:
        own_gap, nearest_slots = jax.lax.top_k(-own_gap, config.nearby_obstacles)
        own_gap = -own_gap
        nearest_ids = nearest_slots if indices is None else jnp.take_along_axis(
            indices, nearest_slots, axis=1)
        gaps = signed_distance_to_listed(flat, obstacles, nearest_ids)
        gaps = jnp.where(jnp.isinf(own_gap)[:, None, :], jnp.inf, gaps)  # unlisted slots
    else:
        gaps = signed_distance_to_obstacles(flat.reshape(-1, 2), obstacles).reshape(
            *flat.shape[:2], -1)
    nearest = jnp.min(gaps, axis=-1, initial=jnp.inf).reshape(points.shape[:3])
    # an agent already nearer than `clearance` (pressed against a wall) may keep its distance:
    # otherwise every path, even the one along the wall, would count as blocked
    own_nearest = jnp.min(own_gap, axis=-1, initial=jnp.inf)
    allowed = jnp.minimum(config.clearance, own_nearest - _SAMPLING_SLACK)
    clear = jnp.min(nearest, axis=-1) > allowed[:, None]  # [N, K]
    if config.straight_gap_step is not None:
        step = config.straight_gap_step
        rounded = jnp.floor((own_nearest - _SAMPLING_SLACK) / step) * step
        clear = clear.at[:, 0].set(jnp.min(nearest[:, 0], axis=-1)
                                   > jnp.minimum(config.clearance, rounded))
    obstacle_blocked = ~clear[:, 0]
    if config.agent_clearance is not None:
        agent_gaps, own_agent_gap = _nearest_agent_gaps(position, flat, params, config)
        allowed = jnp.minimum(config.agent_clearance, own_agent_gap - _SAMPLING_SLACK)
        clear &= jnp.min(agent_gaps.reshape(points.shape[:3]), axis=-1) > allowed[:, None]
    first_clear = jnp.argmax(clear, axis=-1)
    turn = ~clear[:, 0] & jnp.any(clear, axis=-1)
    if config.stall_speed is not None and velocity is not None:
        stalled = safe_norm(velocity) < config.stall_speed
        if obstacles_always:
            turn = turn & (stalled | obstacle_blocked)
        else:
            # sliding along an obstacle it is pressed against, without getting nearer its goal
            sliding = (dot(velocity, ahead) < config.stall_speed) & (
                own_nearest < config.clearance)
            turn = turn & (stalled | sliding)
    chosen = jnp.take_along_axis(directions, first_clear[:, None, None], axis=1)[:, 0]
    sub_goal = position + reach[:, None] * chosen
    return jnp.where(turn[:, None], sub_goal, state.goals)


def for_rollouts(controller: Callable, episode_axis: str | None) -> Callable:
    """`controller` told that it runs in closed-loop rollouts vmapped over episodes along the
    axis named `episode_axis`, or on one episode, not vmapped, where it is None (the kinds
    that use it: GcbfController); others are returned as they are."""
    told = getattr(controller, "for_rollouts", None)
    return controller if told is None else told(episode_axis)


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

    def for_rollouts(self, episode_axis: str | None) -> Detouring:
        return Detouring(for_rollouts(self.inner, episode_axis), self.config)

    def __call__(self, weights, state: EnvState, params: WorldParams) -> Array:
        # every env's edge features are [x, y] or [x, y, vx, vy] (mastl_cli.envs)
        env = self.inner.env
        embedding = env.edge_embedding(state.agents)
        # without agents as blockers obstacles turn it whenever they block, so no velocity
        # is needed then and the second evaluation is skipped
        from_action = (embedding.shape[1] < 4 and self.config.stall_speed is not None
                       and self.config.agent_clearance is not None)
        if from_action:
            # no velocity in the state (the single integrator): the one the controller's
            # action toward the agent's own goal gives, so that an agent whose path other
            # agents block but who still moves is not turned (a second controller evaluation
            # per step); obstacles turn it whenever they block, as before the gate
            action = self.inner(weights, state, params)
            velocity = (env.dynamics(state.agents, action, params)[:, :2]
                        - state.agents[:, :2]) / params.dt
        else:
            velocity = embedding[:, 2:4] if embedding.shape[1] >= 4 else None
        goals = detour_goals(state, params, self.config, velocity,
                             obstacles_always=from_action)
        return self.inner(weights, state._replace(goals=goals), params)


__all__ = ["DetourConfig", "Detouring", "detour_goals"]
