"""LiDAR: rays from each agent against obstacle sides (every side, or those of the obstacles an
ObstacleGrid lists within reach of the agent), vectorised over agents, rays, sides."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from mastl_cli.envs.geometry import cross_2d
from mastl_cli.envs.obstacle_grid import ObstacleGrid, obstacles_in_reach
from mastl_cli.envs.obstacles import Obstacles, obstacle_corners, obstacle_edges


class LidarScan(NamedTuple):
    distances: Array  # [N, n_rays] distance to the nearest hit, max_range where nothing is hit
    hit_points: Array  # [N, n_rays, 2] position + distance * direction (at max range if no hit)


def ray_directions(n_rays: int) -> Array:
    """[n_rays, 2] unit vectors at angles 2 pi k / n_rays."""
    angles = jnp.arange(n_rays) * (2 * jnp.pi / max(n_rays, 1))
    return jnp.stack([jnp.cos(angles), jnp.sin(angles)], axis=-1)


def lidar_scan(positions: Array, obstacles: Obstacles, n_rays: int, max_range: float,
               grid: ObstacleGrid | None = None) -> LidarScan:
    """Cast n_rays rays of length max_range from each of the [N, 2] positions.

    Ray p + t d meets side a + s (b - a) where t = (a - p) x e / (d x e) and
    s = (a - p) x d / (d x e), with e = b - a; a hit needs t >= 0 and 0 <= s <= 1. Rays parallel
    to a side never count as hitting it. Memory is N * n_rays * 4M floats, or with `grid` (built
    for a sensing radius >= max_range) N * n_rays * 4 * reach_capacity, with the same result.
    """
    if grid is None:
        starts, ends = obstacle_edges(obstacles)
        return _cast(positions, starts[None], ends[None], None, n_rays, max_range)
    indices, mask = obstacles_in_reach(grid, positions, obstacles.centers.shape[0])
    corners = obstacle_corners(obstacles)[indices]  # [N, K, 4, 2]
    n_agents = positions.shape[0]
    starts = corners.reshape(n_agents, -1, 2)
    ends = jnp.roll(corners, -1, axis=2).reshape(n_agents, -1, 2)
    return _cast(positions, starts, ends, jnp.repeat(mask, 4, axis=1), n_rays, max_range)


def _cast(positions: Array, starts: Array, ends: Array, side_mask: Array | None, n_rays: int,
          max_range: float) -> LidarScan:
    """starts, ends [1 or N, S, 2]: the sides each agent tests; side_mask [N, S] or None.

    The sides run along the leading axis of the [S, N, R] tests, so the nearest hit is a
    reduction over a major axis: XLA on the CPU reduces a minor axis several times slower
    (N = 32 x 30 episodes, 128 sides: 12.8 ms with sides last, 1.9 ms first; same result)."""
    directions = ray_directions(n_rays)
    sides = jnp.swapaxes(ends - starts, 0, 1)[:, :, None, :]  # [S, 1 or N, 1, 2]
    to_start = (jnp.swapaxes(starts, 0, 1) - positions[None, :, :])[:, :, None, :]  # [S, N, 1, 2]
    ray = directions[None, None, :, :]  # [1, 1, R, 2]
    denominator = cross_2d(ray, sides)  # [S, ., R]
    parallel = denominator == 0
    safe_denominator = jnp.where(parallel, 1.0, denominator)
    along_ray = cross_2d(to_start, sides) / safe_denominator  # [S, N, R]
    along_side = cross_2d(to_start, ray) / safe_denominator
    hit = ~parallel & (along_ray >= 0) & (along_side >= 0) & (along_side <= 1)
    if side_mask is not None:
        hit &= side_mask.T[:, :, None]
    distances = jnp.min(along_ray, axis=0, initial=max_range, where=hit)
    hit_points = positions[:, None, :] + distances[..., None] * directions[None, :, :]
    return LidarScan(distances=distances, hit_points=hit_points)
