"""CE: the centralized counterexample-guided planner the paper compares with (Dawson and Fan,
"Robust Counterexample-guided Optimization for Planning from Differentiable Temporal Logic",
IROS 2022), as the paper ran it: one optimisation over every agent's waypoints on the smooth
STL robustness, with no collision terms, made robust to where the agents start.

The design parameters are the waypoints [N, T+1, 2]; the exogenous parameters are offsets of
the agents' start positions within +-start_range. The planning-time simulation is the follower
the closed loop runs, without collision avoidance: each agent heads for waypoint t until it is
within the goal radius, and the spec is scored where it gets there (the reach trace,
mastl_cli.planning.losses.entry_points, a straight-line approach from the offset start). A
time-synchronous rollout of the dynamics (k steps per waypoint) is no model of that follower:
the cars take two to three times the plan's k T steps in closed loop, so no plan meets its
deadlines (measured on seq, bench/notes/2026-12-17-ce.md). An agent's robustness is the
smaller of its waypoints' and its reach trace's, so the plan itself satisfies the spec too.

The plan starts from `warm_steps` Adam steps on the waypoints' own robustness. Then each round
re-optimises it (Adam) on the mean hinged robustness over the counterexamples found so far,
and an adversary (projected Adam from a random offset) looks for the start offsets that lower
every agent's robustness most; they join the set. The rounds end once the adversary's offsets
(and the true starts) leave every agent's exact robustness >= 0, or after `rounds`. Agents do
not interact, so the cost grows linearly in N.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import Array

from mastl_cli.envs import EnvState
from mastl_cli.errors import MastlError
from mastl_cli.planning.losses import trace_robustness
from mastl_cli.sim import FollowConfig
from mastl_cli.stl import CompiledSpec


@dataclass(frozen=True)
class CeConfig:
    start_range: float = 0.2  # m: the adversary moves each start within this box
    warm_steps: int = 1000  # Adam steps on the waypoints' own robustness, before any round
    rounds: int = 5  # counterexample rounds at most (the set holds rounds + 1 offsets)
    plan_steps: int = 150  # Adam steps on the plan per round
    attack_steps: int = 20  # projected Adam steps of the adversary per round
    learning_rate: float = 0.05  # m per plan step, about
    attack_learning_rate: float = 0.02  # m per adversary step, about
    temperature: float = 20.0  # smooth max / min (the learned planners' default)
    robustness_target: float = 0.15  # the plan's robustness counts up to this (a hinge)
    goal_radius: float = FollowConfig.goal_radius  # the follower's r_goal
    seed: int = 0  # the adversary's random starting offsets

    def __post_init__(self):
        if not self.start_range >= 0 or min(self.warm_steps, self.rounds,
                                            self.attack_steps) < 0 or self.plan_steps < 1:
            raise MastlError("CE needs start_range >= 0, warm_steps, rounds and attack_steps "
                             ">= 0 and plan_steps >= 1")
        if not (self.learning_rate > 0 and self.attack_learning_rate > 0
                and self.temperature > 0):
            raise MastlError("CE's learning rates and temperature must be > 0")


class CePlan(NamedTuple):
    waypoints: Array  # [N, T+1, 2]
    rounds: Array  # counterexample rounds run (int32)
    worst_robustness: Array  # [N]: exact robustness under the last adversary's offsets


def ce_status(plan: CePlan) -> tuple[str, ...]:
    """Per agent: "ok" where the last adversary found no violating start, else
    "counterexample" (the plan is still returned)."""
    return tuple("ok" if value >= 0 else "counterexample"
                 for value in jax.device_get(plan.worst_robustness).tolist())


def executed_robustness(spec: CompiledSpec, waypoints: Array, starts: Array,
                        goal_radius: float, temperature: float | None) -> Array:
    """Per agent [N]: the smaller of the waypoints' [N, T+1, 2] and their reach trace's
    robustness, the follower starting at `starts` [N, 2] (exact for temperature None)."""
    return trace_robustness(spec, waypoints, starts, "reach", goal_radius, temperature,
                            "logsumexp")


class _Problem(NamedTuple):
    spec: CompiledSpec
    starts: Array  # [N, 2]
    config: CeConfig

    def robustness(self, waypoints: Array, offsets: Array, smooth: bool = True) -> Array:
        return executed_robustness(self.spec, waypoints, self.starts + offsets,
                                   self.config.goal_radius,
                                   self.config.temperature if smooth else None)


def _set_objective(problem: _Problem, waypoints: Array, counterexamples: Array,
                   used: Array) -> Array:
    """-(mean over the counterexamples in use [K] of the hinged smooth robustness), summed
    over agents: the loss each round's plan descends."""
    robustness = jax.vmap(lambda offsets: problem.robustness(waypoints, offsets))(
        counterexamples)  # [K, N]
    hinged = jnp.minimum(robustness, problem.config.robustness_target)
    weights = used.astype(hinged.dtype) / jnp.sum(used)
    return -jnp.sum(weights[:, None] * hinged)


def _waypoint_objective(problem: _Problem, waypoints: Array) -> Array:
    """-(hinged smooth robustness of the waypoints alone), summed over agents."""
    config = problem.config
    return -jnp.sum(jnp.minimum(problem.spec.robustness(waypoints, config.temperature),
                                config.robustness_target))


def _descend(loss, waypoints: Array, learning_rate: float, steps: int) -> Array:
    optimizer = optax.adam(learning_rate)
    gradient = jax.grad(loss)

    def step(carry, _):
        plan, state = carry
        updates, state = optimizer.update(gradient(plan), state, plan)
        return (optax.apply_updates(plan, updates), state), None

    (plan, _), _ = jax.lax.scan(step, (waypoints, optimizer.init(waypoints)), None,
                                length=steps)
    return plan


def worst_start_offsets(spec: CompiledSpec, starts: Array, waypoints: Array, config: CeConfig,
                        key: Array) -> Array:
    """The adversary: start offsets [N, 2] within +-config.start_range that lower each
    agent's smooth robustness, by projected Adam from a random offset."""
    return _attack(_Problem(spec, starts, config), waypoints, key)


def _attack(problem: _Problem, waypoints: Array, key: Array) -> Array:
    config = problem.config
    bound = config.start_range
    optimizer = optax.adam(config.attack_learning_rate)
    # the agents do not interact, so descending the sum descends each agent's own
    gradient = jax.grad(lambda offsets: jnp.sum(problem.robustness(waypoints, offsets)))

    def step(carry, _):
        offsets, state = carry
        updates, state = optimizer.update(gradient(offsets), state, offsets)
        return (jnp.clip(optax.apply_updates(offsets, updates), -bound, bound), state), None

    initial = jax.random.uniform(key, (waypoints.shape[0], 2), waypoints.dtype, -bound, bound)
    (offsets, _), _ = jax.lax.scan(step, (initial, optimizer.init(initial)), None,
                                   length=config.attack_steps)
    return offsets


def initial_waypoints(start: EnvState, length: int) -> Array:
    """Every waypoint at the agent's start: the plan of an agent that stays put."""
    position = start.agents[:, :2]
    return jnp.repeat(position[:, None], length + 1, axis=1)


def plan_ce(spec: CompiledSpec, start: EnvState, length: int,
            config: CeConfig = CeConfig()) -> CePlan:
    """The CE plan of one episode (`start` its state at t = 0, `length` the spec's plan
    length T); pure, jit it."""
    problem = _Problem(spec, start.agents[:, :2], config)
    n_agents = start.agents.shape[0]
    counterexamples = jnp.zeros((config.rounds + 1, n_agents, 2), start.agents.dtype)
    keys = jax.random.split(jax.random.PRNGKey(config.seed), config.rounds + 1)

    def unfinished(carry):
        round_index, _, _, worst = carry
        return (round_index <= config.rounds) & jnp.any(worst < 0)

    def one_round(carry):
        round_index, plan, counterexamples, _ = carry
        used = jnp.arange(config.rounds + 1) <= round_index
        plan = _descend(lambda p: _set_objective(problem, p, counterexamples, used), plan,
                        config.learning_rate, config.plan_steps)
        offsets = _attack(problem, plan, keys[round_index])
        worst = jnp.minimum(problem.robustness(plan, offsets, smooth=False),
                            problem.robustness(plan, jnp.zeros_like(offsets), smooth=False))
        following = jnp.minimum(round_index + 1, config.rounds)
        counterexamples = counterexamples.at[following].set(offsets)
        return round_index + 1, plan, counterexamples, worst

    # from standing still, reaching the regions takes many steps (bench/waypoints_direct.py):
    # taken on the waypoints alone, the rounds then only adjust the plan
    warm = _descend(lambda p: _waypoint_objective(problem, p), initial_waypoints(start, length),
                    config.learning_rate, config.warm_steps)
    initial = (jnp.zeros((), jnp.int32), warm, counterexamples,
               jnp.full((n_agents,), -jnp.inf, start.agents.dtype))
    rounds, plan, _, worst = jax.lax.while_loop(unfinished, one_round, initial)
    return CePlan(plan, rounds, worst)


__all__ = ["CeConfig", "CePlan", "ce_status", "executed_robustness", "initial_waypoints",
           "plan_ce", "worst_start_offsets"]
