"""DoubleIntegrator: state [x, y, vx, vy], action = force on a point mass (GCBF+ limits)."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs.geometry import clip_norm
from mastl_cli.envs.world import WorldParams

STATE_NAMES = ("x", "y", "vx", "vy")
ACTION_DIM = 2


@jax.tree_util.register_static
@dataclass(frozen=True)
class DoubleIntegratorParams(WorldParams):
    max_force: float = 1.0  # each force component is clipped to [-max_force, max_force]
    mass: float = 0.1  # acceleration = force / mass
    # Each velocity component is clipped to [-max_speed, max_speed] after the step, as GCBF+
    # clips every state component to its box bounds (so |v| can reach sqrt(2) * max_speed).
    max_speed: float = 0.5
    # u_ref = -K [p - goal, v] with K = [[kp, 0, kv, 0], [0, kp, 0, kv]], GCBF+'s LQR gain.
    lqr_position_gain: float = 1.585
    lqr_velocity_gain: float = 1.706
    reference_error_cap: float = 0.5  # u_ref sees p - goal scaled to at most this norm


def action_limit(params: DoubleIntegratorParams) -> float:
    """Every action component lies in [-limit, limit]."""
    return params.max_force


def clip_action(actions: Array, params: DoubleIntegratorParams) -> Array:
    return jnp.clip(actions, -action_limit(params), action_limit(params))


def dynamics(agents: Array, actions: Array, params: DoubleIntegratorParams) -> Array:
    """One explicit Euler step of p' = v, v' = u / mass for [N, 4] states and [N, 2] actions."""
    position, velocity = agents[:, :2], agents[:, 2:]
    acceleration = clip_action(actions, params) / params.mass
    next_velocity = jnp.clip(velocity + params.dt * acceleration, -params.max_speed,
                             params.max_speed)
    return jnp.concatenate([position + params.dt * velocity, next_velocity], axis=1)


def reference_control(agents: Array, goals: Array, params: DoubleIntegratorParams) -> Array:
    """LQR toward the goal at rest, with the position error capped in norm so far goals don't
    saturate every agent at full force."""
    position_error = clip_norm(agents[:, :2] - goals, params.reference_error_cap)
    force = -(params.lqr_position_gain * position_error + params.lqr_velocity_gain * agents[:, 2:])
    return clip_action(force, params)


def edge_embedding(agents: Array) -> Array:
    """Edge features are differences of these: the state itself."""
    return agents
