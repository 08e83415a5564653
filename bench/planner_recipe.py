"""Planner recipe ablations: train one planner with config overrides, then score it.

    .venv/bin/python bench/planner_recipe.py seq dubins gnn-ode 600 \
        '{"achievability": "code", "lambda_sep": 10.0, "separation_distance": 0.5}'

Trains in memory (no checkpoint) with PlannerTrainConfig defaults updated by the JSON (and
PlannerConfig's by an optional second JSON, e.g. '{"step_scale": 1.0}'), through
the shipped GCBF+ controller, then plans 10 held-out seeds (1000..1009) at N = 8, 16, 32 and
prints the paper's metrics, plus the fraction of plans that satisfy the spec ("plan sat") and
of agents that reached all their waypoints ("reached").
"""

from __future__ import annotations

import json
import sys
import time

import jax
import jax.numpy as jnp

from mastl_cli.control import resolve_controller
from mastl_cli.dsl import load_spec
from mastl_cli.envs import get_env
from mastl_cli.planning.episodes import planning_episodes, planning_params
from mastl_cli.planning.planner import PlannerConfig, plan_waypoints
from mastl_cli.planning.train_planner import PlannerTrainConfig, make_train
from mastl_cli.sim import FollowConfig, agent_outcomes, simulate, summarize
from mastl_cli.stl import compile_spec


def main() -> None:
    spec_name, env_name, kind, steps = sys.argv[1:5]
    overrides = json.loads(sys.argv[5]) if len(sys.argv) > 5 else {}
    planner_overrides = json.loads(sys.argv[6]) if len(sys.argv) > 6 else {}
    env = get_env(env_name)
    controller, controller_weights, _ = resolve_controller("gcbf+", env)
    spec = load_spec(f"specs/{spec_name}.stl")
    compiled = compile_spec(spec)
    length, interval = spec.plan.length, spec.plan.interval
    planner = PlannerConfig(kind=kind, **planner_overrides)
    config = PlannerTrainConfig(**{**overrides, "steps": int(steps)})
    trainer = make_train(env, spec, planner, config, controller, controller_weights)
    state = trainer.init()
    started = time.perf_counter()
    for _ in range(config.steps):
        state, metrics = trainer.iterate(state)
    jax.block_until_ready(state.weights)
    seconds = time.perf_counter() - started
    params = planning_params(env)
    plan = jax.jit(jax.vmap(lambda s: plan_waypoints(state.weights, s, env, params, planner,
                                                     length)))
    for n_agents in (8, 16, 32):
        episodes = planning_episodes(env, params, n_agents, list(range(1000, 1010)))
        waypoints = plan(episodes)
        rollout = simulate(env, params, episodes, waypoints, interval, controller,
                           controller_weights, FollowConfig())
        summary = summarize(agent_outcomes(rollout.final, compiled))
        plan_sat = float(jnp.mean(compiled.robustness(waypoints) >= 0))
        reached = float(jnp.mean(rollout.final.reach_step[..., -1] >= 0))
        print(f"| {spec_name} | {kind} | {json.dumps(overrides)} {json.dumps(planner_overrides)} | "
              f"{steps} | {seconds:.0f} | "
              f"{n_agents} | {plan_sat:.2f} | {reached:.2f} | {summary.finish_rate:.3f} | "
              f"{summary.safety_rate:.3f} | {summary.success_rate:.3f} |", flush=True)


if __name__ == "__main__":
    main()
