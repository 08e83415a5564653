"""From a plan file to the arrays a rollout needs, checked against the env."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from mastl_cli.envs import Env, EnvState, Obstacles, WorldParams, get_env
from mastl_cli.io.plan_json import Plan, PlanError


class Episode(NamedTuple):
    env: Env
    params: WorldParams
    start: EnvState  # one episode, unbatched
    waypoints: Array  # [N, T+1, 2]


def plan_episode(plan: Plan) -> Episode:
    """The env, its params (the plan's area and obstacles) and the start state of a plan."""
    env = get_env(plan.env)
    if plan.start_states.shape[1] != env.state_dim:
        raise PlanError(
            f"the plan's start states have {plan.start_states.shape[1]} columns but env "
            f"'{env.name}' has states ({', '.join(env.state_names)}); was it made for "
            "another env?")
    params = dataclasses.replace(env.params, area_size=plan.area_size,
                                 n_obstacles=len(plan.obstacle_angles))
    obstacles = Obstacles(centers=jnp.asarray(plan.obstacle_centers, jnp.float32),
                          half_sizes=jnp.asarray(plan.obstacle_half_sizes, jnp.float32),
                          angles=jnp.asarray(plan.obstacle_angles, jnp.float32))
    waypoints = jnp.asarray(plan.waypoints, jnp.float32)
    start = EnvState(agents=jnp.asarray(plan.start_states, jnp.float32),
                     goals=waypoints[:, 0], obstacles=obstacles)
    return Episode(env, params, start, waypoints)
