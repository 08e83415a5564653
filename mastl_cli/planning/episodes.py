"""Planning episodes: the same seed gives the same starts (and obstacles) for every planner."""

from __future__ import annotations

import dataclasses

import jax

from mastl_cli.envs import Env, EnvState, WorldParams

PLANNING_AREA = 4.0  # the specs' regions lie in [-0.5, 2.5]^2; agents start in [0, 4]^2


def planning_params(env: Env, n_obstacles: int = 0,
                    area_size: float = PLANNING_AREA) -> WorldParams:
    return dataclasses.replace(env.params, n_obstacles=n_obstacles, area_size=area_size)


def planning_episode(env: Env, params: WorldParams, n_agents: int, seed: int) -> EnvState:
    return env.reset(jax.random.PRNGKey(seed), params, n_agents)


def planning_episodes(env: Env, params: WorldParams, n_agents: int,
                      seeds: list[int]) -> EnvState:
    """Episodes [S, N, ...] for `seeds`, each equal to planning_episode(..., seed)."""
    keys = jax.vmap(jax.random.PRNGKey)(jax.numpy.asarray(seeds))
    return jax.vmap(lambda key: env.reset(key, params, n_agents))(keys)
