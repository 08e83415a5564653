"""The GCBF+ paper's controller test: random starts and goals, a fixed number of steps.

safety:  never closer than 2r to another agent nor than r to an obstacle, over the whole run;
finish:  within `goal_tolerance` of its goal at the last step (finish_ever: at any step, as the
         GCBF+ code counts it);
success: both. Rates are over (episode, agent) pairs. Agents that reach their goal stay under
the controller there, so the others can push them off it.

Two measures of how the controller moves a crowd:
deadlock_rate:   of the agent-steps in which an agent is not within `goal_tolerance` of its
                 goal, the share in which it moves slower than `stall_speed` of its speed
                 limit;
min_distance_p5: the 5th percentile over (episode, agent) pairs of each agent's closest
                 approach to another agent during the run (approaches beyond the sensing
                 radius are not seen; None if most agents never come that close).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from mastl_cli.envs import (
    GOAL_REGION_CENTRES,
    GOAL_REGION_SIDE,
    Env,
    EnvState,
    WorldParams,
    attach_obstacle_grid,
    is_unsafe,
    min_agent_distance,
    min_obstacle_distance,
)
from mastl_cli.envs.geometry import squared_norm
from mastl_cli.sim.closed_loop import map_episodes

# Episodes are at least as long as the GCBF+ paper's test (1024 steps), and in a larger area
# last this many times the steps needed to cross the farthest start-goal distance at the speed
# limit: the reference controllers slow down near the goal and around others.
MIN_EPISODE_STEPS = 1024
CROSSING_MARGIN = 2.0


def default_max_steps(params: WorldParams, goals: str = "random") -> int:
    """MIN_EPISODE_STEPS, or CROSSING_MARGIN times the steps to cross the diagonal of the box
    that holds every start (the area) and goal (the area, or the goal regions) at
    params.max_speed, whichever is more."""
    low, high = 0.0, params.area_size
    if goals == "regions":
        half = GOAL_REGION_SIDE / 2
        low = min(low, min(min(c) for c in GOAL_REGION_CENTRES) - half)
        high = max(high, max(max(c) for c in GOAL_REGION_CENTRES) + half)
    farthest = math.sqrt(2.0) * (high - low)
    crossing = farthest / (params.max_speed * params.dt)
    return max(MIN_EPISODE_STEPS, math.ceil(CROSSING_MARGIN * crossing))


@dataclass(frozen=True)
class GoalReachingConfig:
    max_steps: int = 1024
    goal_tolerance: float = 0.1  # 2 agent radii
    stall_speed: float = 0.01  # share of the env's speed limit below which an agent stalls
    goals: str = "random"  # mastl_cli.envs.GOAL_MODES
    chunk: int = 128


class Tally(NamedTuple):
    """What a run accumulates per (episode, agent), [B, N] each."""

    unsafe: Array  # bool: was unsafe at some step
    reached: Array  # bool: was within goal_tolerance at some step
    closest: Array  # closest approach to another agent (inf beyond the sensing radius)
    stalled_steps: Array  # int: steps away from the goal moving slower than the stall speed
    away_steps: Array  # int: steps away from the goal


class GoalReachingResult(NamedTuple):
    safe: Array  # [B, N] bool
    finished: Array  # [B, N] bool: within goal_tolerance at the end
    finished_ever: Array  # [B, N] bool
    closest: Array  # [B, N]
    stalled_steps: Array  # [B, N] int
    away_steps: Array  # [B, N] int

    def rates(self) -> dict:
        safe, finished = np.asarray(self.safe), np.asarray(self.finished)
        away = int(np.sum(self.away_steps))
        closest_p5 = float(np.percentile(np.asarray(self.closest), 5))
        return {"safety_rate": float(safe.mean()), "finish_rate": float(finished.mean()),
                "success_rate": float((safe & finished).mean()),
                "finish_ever_rate": float(np.asarray(self.finished_ever).mean()),
                "deadlock_rate": float(np.sum(self.stalled_steps)) / away if away else 0.0,
                "min_distance_p5": closest_p5 if np.isfinite(closest_p5) else None}


def _tally_step(tally: Tally, state: EnvState, moved: EnvState, params: WorldParams,
                config: GoalReachingConfig) -> Tally:
    gap = jnp.sqrt(squared_norm(state.agents[:, :2] - state.goals))
    at_goal = gap < config.goal_tolerance
    speed = jnp.sqrt(squared_norm(moved.agents[:, :2] - state.agents[:, :2])) / params.dt
    stalled = ~at_goal & (speed < config.stall_speed * params.max_speed)
    # one neighbour search serves both the closest approach and the collision check
    closest = min_agent_distance(state, params)
    unsafe = (closest < 2 * params.agent_radius) | (
        min_obstacle_distance(state) < params.agent_radius)
    return Tally(tally.unsafe | unsafe, tally.reached | at_goal,
                 jnp.minimum(tally.closest, closest), tally.stalled_steps + stalled,
                 tally.away_steps + ~at_goal)


@partial(jax.jit, static_argnames=("env", "params", "controller", "steps", "config"))
def _advance(states: EnvState, tally: Tally, weights, *, env, params, controller, steps,
             config):
    def one_episode(controller, state, tally):
        def body(carry, _):
            state, tally = carry
            moved = env.step(state, controller(weights, state, params), params)
            return (moved, _tally_step(tally, state, moved, params, config)), None

        (state, tally), _ = jax.lax.scan(body, (state, tally), None, length=steps)
        return state, tally

    return map_episodes(one_episode, controller, states, tally)


def goal_reaching(env: Env, params: WorldParams, n_agents: int, seeds: Array,
                  controller: Callable, weights=None,
                  config: GoalReachingConfig = GoalReachingConfig(),
                  on_progress: Callable[[int, int], None] | None = None) -> GoalReachingResult:
    """Episodes from env.reset(PRNGKey(seed), goals=config.goals) for each seed, run to
    config.max_steps."""
    states = jax.vmap(lambda seed: env.reset(jax.random.PRNGKey(seed), params, n_agents,
                                             goals=config.goals))(jnp.asarray(seeds))
    states = attach_obstacle_grid(states, params)  # once per episode; a no-op for few obstacles
    shape = states.goals.shape[:2]
    tally = Tally(jnp.zeros(shape, bool), jnp.zeros(shape, bool), jnp.full(shape, jnp.inf),
                  jnp.zeros(shape, jnp.int32), jnp.zeros(shape, jnp.int32))
    done = 0
    while done < config.max_steps:
        steps = min(config.chunk, config.max_steps - done)
        states, tally = _advance(states, tally, weights, env=env, params=params,
                                 controller=controller, steps=steps, config=config)
        done += steps
        if on_progress is not None:
            jax.block_until_ready(tally)
            on_progress(done, config.max_steps)
    final_unsafe = jax.vmap(lambda s: is_unsafe(s, params))(states)
    final_closest = jax.vmap(lambda s: min_agent_distance(s, params))(states)
    gap = jnp.linalg.norm(states.agents[..., :2] - states.goals, axis=-1)
    finished = gap < config.goal_tolerance
    return GoalReachingResult(~(tally.unsafe | final_unsafe), finished,
                              tally.reached | finished,
                              jnp.minimum(tally.closest, final_closest), tally.stalled_steps,
                              tally.away_steps)
