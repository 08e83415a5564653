"""The GCBF+ paper's controller test: random starts and goals, a fixed number of steps.

safety:  never closer than 2r to another agent nor than r to an obstacle, over the whole run;
finish:  within `goal_tolerance` of its goal at the last step;
success: both. Rates are over (episode, agent) pairs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs import Env, EnvState, WorldParams, is_unsafe


@dataclass(frozen=True)
class GoalReachingConfig:
    max_steps: int = 1024
    goal_tolerance: float = 0.1  # 2 agent radii
    chunk: int = 128


class GoalReachingResult(NamedTuple):
    safe: Array  # [B, N] bool
    finished: Array  # [B, N] bool

    def rates(self) -> dict:
        safe, finished = jnp.asarray(self.safe), jnp.asarray(self.finished)
        return {"safety_rate": float(safe.mean()), "finish_rate": float(finished.mean()),
                "success_rate": float((safe & finished).mean())}


@partial(jax.jit, static_argnames=("env", "params", "controller", "steps"))
def _advance(states: EnvState, unsafe: Array, weights, *, env, params, controller, steps):
    def one_episode(state, was_unsafe):
        def body(carry, _):
            state, was_unsafe = carry
            moved = env.step(state, controller(weights, state, params), params)
            return (moved, was_unsafe | is_unsafe(state, params)), None

        (state, was_unsafe), _ = jax.lax.scan(body, (state, was_unsafe), None, length=steps)
        return state, was_unsafe

    return jax.vmap(one_episode)(states, unsafe)


def goal_reaching(env: Env, params: WorldParams, n_agents: int, seeds: Array,
                  controller: Callable, weights=None,
                  config: GoalReachingConfig = GoalReachingConfig(),
                  on_progress: Callable[[int, int], None] | None = None) -> GoalReachingResult:
    """Episodes from env.reset(PRNGKey(seed)) for each seed, run to config.max_steps."""
    states = jax.vmap(lambda seed: env.reset(jax.random.PRNGKey(seed), params, n_agents))(
        jnp.asarray(seeds))
    unsafe = jnp.zeros(states.goals.shape[:2], bool)
    done = 0
    while done < config.max_steps:
        steps = min(config.chunk, config.max_steps - done)
        states, unsafe = _advance(states, unsafe, weights, env=env, params=params,
                                  controller=controller, steps=steps)
        done += steps
        if on_progress is not None:
            jax.block_until_ready(unsafe)
            on_progress(done, config.max_steps)
    final_unsafe = jax.vmap(lambda s: is_unsafe(s, params))(states)
    gap = jnp.linalg.norm(states.agents[..., :2] - states.goals, axis=-1)
    return GoalReachingResult(~(unsafe | final_unsafe), gap < config.goal_tolerance)
