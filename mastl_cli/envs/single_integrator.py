"""SingleIntegrator: state [x, y], action = velocity (GCBF+ limits)."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs.geometry import clip_norm
from mastl_cli.envs.world import WorldParams

STATE_NAMES = ("x", "y")
ACTION_DIM = 2


@jax.tree_util.register_static
@dataclass(frozen=True)
class SingleIntegratorParams(WorldParams):
    max_speed: float = 1.0  # each velocity component is clipped to [-max_speed, max_speed]
    lqr_gain: float = 1.3845  # K = lqr_gain * I, the LQR gain GCBF+ uses for u_ref
    reference_error_cap: float = 0.5  # u_ref sees p - goal scaled to at most this norm


def action_limit(params: SingleIntegratorParams) -> float:
    """Every action component lies in [-limit, limit]."""
    return params.max_speed


def clip_action(actions: Array, params: SingleIntegratorParams) -> Array:
    return jnp.clip(actions, -action_limit(params), action_limit(params))


def dynamics(agents: Array, actions: Array, params: SingleIntegratorParams) -> Array:
    """One explicit Euler step of p' = u for [N, 2] states and [N, 2] actions."""
    return agents + params.dt * clip_action(actions, params)


def reference_control(agents: Array, goals: Array, params: SingleIntegratorParams) -> Array:
    """LQR toward the goal, u = -K e, with e = p - goal capped in norm so far goals don't
    saturate every agent at full speed."""
    error = clip_norm(agents - goals, params.reference_error_cap)
    return clip_action(-params.lqr_gain * error, params)


def edge_embedding(agents: Array) -> Array:
    """Edge features are differences of these: the state itself."""
    return agents
