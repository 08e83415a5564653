"""Multi-layer perceptrons as plain parameter dicts and pure apply functions."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from jax import Array


def init_dense(key: Array, n_in: int, n_out: int, scale: float = 1.0) -> dict:
    """Lecun-normal kernel (times `scale`), zero bias."""
    kernel = jax.random.normal(key, (n_in, n_out)) * (scale / jnp.sqrt(n_in))
    return {"kernel": kernel, "bias": jnp.zeros(n_out)}


def apply_dense(params: dict, x: Array) -> Array:
    return x @ params["kernel"] + params["bias"]


def init_mlp(key: Array, sizes: tuple[int, ...]) -> dict:
    """sizes = (n_in, hidden..., n_out): a dense layer between each consecutive pair."""
    keys = jax.random.split(key, len(sizes) - 1)
    return {f"layer_{i}": init_dense(k, sizes[i], sizes[i + 1]) for i, k in enumerate(keys)}


def apply_mlp(params: dict, x: Array, activation: Callable = jax.nn.relu,
              activate_last: bool = True) -> Array:
    n_layers = len(params)
    for i in range(n_layers):
        x = apply_dense(params[f"layer_{i}"], x)
        if activate_last or i < n_layers - 1:
            x = activation(x)
    return x
