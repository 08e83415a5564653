"""DubinsCar: state [x, y, theta, v], action [turn control, acceleration] (GCBF+ limits)."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs.geometry import safe_norm, wrap_angle
from mastl_cli.envs.world import WorldParams

STATE_NAMES = ("x", "y", "theta", "v")
ACTION_DIM = 2


@jax.tree_util.register_static
@dataclass(frozen=True)
class DubinsCarParams(WorldParams):
    n_rays: int = 16
    max_control: float = 3.0  # both action components are clipped to [-max_control, max_control]
    turn_rate_per_control: float = 20.0  # theta' = turn_rate_per_control * u[0]
    max_speed: float = 0.8  # v is clipped to [-max_speed, max_speed] after the step
    # u_ref gains: turn rate per rad of heading error (1/s), target speed per metre of distance
    # to the goal (1/s), acceleration per m/s of speed error (1/s).
    heading_gain: float = 5.0
    speed_gain: float = 1.5
    acceleration_gain: float = 3.0


def action_limit(params: DubinsCarParams) -> float:
    """Every action component lies in [-limit, limit]."""
    return params.max_control


def clip_action(actions: Array, params: DubinsCarParams) -> Array:
    return jnp.clip(actions, -action_limit(params), action_limit(params))


def dynamics(agents: Array, actions: Array, params: DubinsCarParams) -> Array:
    """One explicit Euler step of x' = v cos theta, y' = v sin theta, theta' = 20 u0, v' = u1.

    theta is left unwrapped so trajectories stay continuous (and differentiable) in it.
    """
    x, y, theta, speed = agents[:, 0], agents[:, 1], agents[:, 2], agents[:, 3]
    controls = clip_action(actions, params)
    dt = params.dt
    next_speed = jnp.clip(speed + dt * controls[:, 1], -params.max_speed, params.max_speed)
    return jnp.stack([x + dt * speed * jnp.cos(theta), y + dt * speed * jnp.sin(theta),
                      theta + dt * params.turn_rate_per_control * controls[:, 0], next_speed],
                     axis=1)


def reference_control(agents: Array, goals: Array, params: DubinsCarParams) -> Array:
    """Proportional heading and speed control toward the goal, in the style of GCBF+'s u_ref.

    Turn rate is proportional to the wrapped heading error to the goal. The target speed is
    proportional to the distance times cos(heading error): it slows while the car is misaligned
    and drives backwards toward a goal behind it; acceleration is proportional to the speed
    error. On the goal the heading error is defined as 0, so the car just brakes.
    """
    theta, speed = agents[:, 2], agents[:, 3]
    to_goal = goals - agents[:, :2]
    heading = jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=-1)
    on_goal = jnp.sum(to_goal**2, axis=-1, keepdims=True) == 0
    # arctan2 has a NaN gradient at (0, 0); on the goal, aim along the current heading instead.
    aim = jnp.where(on_goal, heading, to_goal)
    heading_error = wrap_angle(jnp.arctan2(aim[:, 1], aim[:, 0]) - theta)
    turn_rate = params.heading_gain * heading_error
    target_speed = jnp.clip(params.speed_gain * safe_norm(to_goal) * jnp.cos(heading_error),
                            -params.max_speed, params.max_speed)
    acceleration = params.acceleration_gain * (target_speed - speed)
    return clip_action(jnp.stack([turn_rate / params.turn_rate_per_control, acceleration], axis=1),
                       params)


def edge_embedding(agents: Array) -> Array:
    """Edge features are differences of [x, y, v cos theta, v sin theta]."""
    theta, speed = agents[:, 2], agents[:, 3]
    return jnp.stack([agents[:, 0], agents[:, 1], speed * jnp.cos(theta), speed * jnp.sin(theta)],
                     axis=1)
