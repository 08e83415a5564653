"""Small vector helpers whose values and gradients stay finite at zero-length vectors."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def squared_norm(vectors: Array) -> Array:
    """Sum of squares over the last axis, written out as x^2 + y^2 for 2-D vectors: XLA on the
    CPU reduces a minor axis of length 2 far slower than it adds two slices (min over 8
    neighbours of 48 points' squared gaps, 30 x 32 agents: 7.6 ms as a reduction, 0.38 ms
    written out). XLA may fuse the sum into a multiply-add, so it can differ from a reduction
    by an ulp: use it where comparisons, rankings or losses depend on it, not where a value
    must equal a reference's bit for bit."""
    if vectors.shape[-1] == 2:
        return vectors[..., 0] ** 2 + vectors[..., 1] ** 2
    return jnp.sum(vectors**2, axis=-1)


def dot(a: Array, b: Array) -> Array:
    """Inner product over the last axis (written out for 2-D vectors, see squared_norm)."""
    if a.shape[-1] == 2 and b.shape[-1] == 2:
        return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    return jnp.sum(a * b, axis=-1)


def safe_norm(vectors: Array) -> Array:
    """Euclidean norm over the last axis, with gradient 0 (not NaN) at the zero vector."""
    # a reduction, not squared_norm: the written-out sum may fuse into a multiply-add and move
    # a reference controller's clipped error by an ulp (every rollout would then change)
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
