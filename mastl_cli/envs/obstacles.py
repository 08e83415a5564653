"""Rotated rectangular obstacles with fixed-shape arrays, so M = 0 and vmap both work."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs.geometry import safe_norm


class Obstacles(NamedTuple):
    """M rectangles. The first local axis of rectangle m points at angle `angles[m]` from +x."""

    centers: Array  # [M, 2]
    half_sizes: Array  # [M, 2] half side lengths along the rectangle's own axes
    angles: Array  # [M] radians


def sample_obstacles(key: Array, n_obstacles: int, area_size: float,
                     side_range: tuple[float, float]) -> Obstacles:
    """Centres uniform in [0, area_size]^2, sides uniform in side_range, angles in [0, 2 pi)."""
    center_key, side_key, angle_key = jax.random.split(key, 3)
    centers = jax.random.uniform(center_key, (n_obstacles, 2), minval=0.0, maxval=area_size)
    sides = jax.random.uniform(side_key, (n_obstacles, 2), minval=side_range[0],
                               maxval=side_range[1])
    angles = jax.random.uniform(angle_key, (n_obstacles,), minval=0.0, maxval=2 * jnp.pi)
    return Obstacles(centers=centers, half_sizes=sides / 2, angles=angles)


def obstacle_corners(obstacles: Obstacles) -> Array:
    """[M, 4, 2] corners of each rectangle, counter-clockwise."""
    signs = jnp.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    local = signs[None, :, :] * obstacles.half_sizes[:, None, :]
    cos, sin = jnp.cos(obstacles.angles)[:, None], jnp.sin(obstacles.angles)[:, None]
    world_x = cos * local[..., 0] - sin * local[..., 1]
    world_y = sin * local[..., 0] + cos * local[..., 1]
    return obstacles.centers[:, None, :] + jnp.stack([world_x, world_y], axis=-1)


def obstacle_edges(obstacles: Obstacles) -> tuple[Array, Array]:
    """Start and end points, each [4M, 2], of every rectangle side."""
    corners = obstacle_corners(obstacles)
    next_corners = jnp.roll(corners, -1, axis=1)
    return corners.reshape(-1, 2), next_corners.reshape(-1, 2)


def signed_distance_to_obstacles(points: Array, obstacles: Obstacles) -> Array:
    """[P, M] distance from each point to each rectangle: positive outside, <= 0 inside."""
    offset = points[:, None, :] - obstacles.centers[None, :, :]
    cos, sin = jnp.cos(obstacles.angles), jnp.sin(obstacles.angles)
    local = jnp.stack([cos * offset[..., 0] + sin * offset[..., 1],
                       -sin * offset[..., 0] + cos * offset[..., 1]], axis=-1)
    excess = jnp.abs(local) - obstacles.half_sizes
    outside = safe_norm(jnp.maximum(excess, 0.0))
    inside = jnp.minimum(jnp.max(excess, axis=-1), 0.0)
    return outside + inside
