"""Rotated rectangular obstacles with fixed-shape arrays, so M = 0 and vmap both work."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array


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
    frames = _frames(obstacles)[:, None, :]  # [6, 1, M]
    return _signed_distance(points[:, None, 0], points[:, None, 1], frames)


def signed_distance_to_listed(points: Array, obstacles: Obstacles, indices: Array) -> Array:
    """[N, P, K] distance from each agent's points [N, P, 2] to the obstacles it lists,
    indices [N, K] (as signed_distance_to_obstacles). One gather of a packed table: gathering
    each field apart, and each angle's cosine and sine after, cost about 3x as much on the CPU
    (1024 agents x 200 listed)."""
    frames = _frames(obstacles)[:, indices][:, :, None, :]  # [6, N, 1, K]
    return _signed_distance(points[..., 0, None], points[..., 1, None], frames)


def _frames(obstacles: Obstacles) -> Array:
    """[6, M]: centre x, y, half sizes, cosine and sine of the angle."""
    return jnp.stack([obstacles.centers[:, 0], obstacles.centers[:, 1],
                      obstacles.half_sizes[:, 0], obstacles.half_sizes[:, 1],
                      jnp.cos(obstacles.angles), jnp.sin(obstacles.angles)])


def _signed_distance(x: Array, y: Array, frames: Array) -> Array:
    """The two local axes written out rather than stacked and reduced: XLA on the CPU reduces
    a minor axis of length 2 many times slower (geometry.squared_norm)."""
    center_x, center_y, half_x, half_y, cos, sin = frames
    offset_x, offset_y = x - center_x, y - center_y
    excess_x = jnp.abs(cos * offset_x + sin * offset_y) - half_x
    excess_y = jnp.abs(-sin * offset_x + cos * offset_y) - half_y
    outside_sq = jnp.maximum(excess_x, 0.0) ** 2 + jnp.maximum(excess_y, 0.0) ** 2
    positive = outside_sq > 0  # sqrt's gradient at 0 would be NaN
    outside = jnp.where(positive, jnp.sqrt(jnp.where(positive, outside_sq, 1.0)), 0.0)
    inside = jnp.minimum(jnp.maximum(excess_x, excess_y), 0.0)
    return outside + inside
