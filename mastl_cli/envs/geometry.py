"""Small vector helpers whose values and gradients stay finite at zero-length vectors."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def safe_norm(vectors: Array) -> Array:
    """Euclidean norm over the last axis, with gradient 0 (not NaN) at the zero vector."""
    squared = jnp.sum(vectors**2, axis=-1)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def clip_norm(vectors: Array, max_norm: float) -> Array:
    """Scale each vector (last axis) down so its norm is at most `max_norm`; shorter ones pass."""
    norm = safe_norm(vectors)
    too_long = norm > max_norm
    scale = jnp.where(too_long, max_norm / jnp.where(too_long, norm, 1.0), 1.0)
    return vectors * scale[..., None]


def wrap_angle(angle: Array) -> Array:
    """The same angle in (-pi, pi]; smooth away from the branch cut, unlike a modulo."""
    return jnp.arctan2(jnp.sin(angle), jnp.cos(angle))


def cross_2d(a: Array, b: Array) -> Array:
    """z-component of the cross product of 2-D vectors (last axis)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
