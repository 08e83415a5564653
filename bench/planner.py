"""Learned planners in closed loop: the paper's metrics per spec, planner and N.

    .venv/bin/python bench/planner.py --env dubins --spec seq cover --n 8 16 32 --seeds 10

Plans are made for every seed's episode (seeds 1000.., held out from training's), run with the
shipped GCBF+ controller to the horizon 5 k T, and scored as `mastl simulate` does. Planning
time is the warm mean of one episode's plan (block_until_ready). Diagnostic columns: the
fraction of plans whose exact robustness is >= 0 ("plan sat") and of agents that reached all
their waypoints ("reached").
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp

from mastl_cli.control import resolve_controller
from mastl_cli.dsl import load_spec
from mastl_cli.envs import get_env
from mastl_cli.planning.checkpoints import load_planner, resolve_planner_checkpoint
from mastl_cli.planning.episodes import planning_episodes, planning_params
from mastl_cli.planning.planner import plan_waypoints
from mastl_cli.planning.timing import time_warm
from mastl_cli.sim import FollowConfig, agent_outcomes, simulate, summarize
from mastl_cli.stl import compile_spec

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="dubins")
    parser.add_argument("--spec", nargs="+", default=["seq", "cover", "loop", "branch",
                                                      "signal"])
    parser.add_argument("--planner", nargs="+", default=["gnn-ode", "ode"])
    parser.add_argument("--n", nargs="+", type=int, default=[8, 16, 32])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="one checkpoint for every cell (default: the shipped ones)")
    args = parser.parse_args()
    env = get_env(args.env)
    params = planning_params(env)
    controller, controller_weights, _ = resolve_controller("gcbf+", env)
    seeds = list(range(1000, 1000 + args.seeds))
    print("| spec | planner | N | finish | safety | success | ttr | plan time (ms) | "
          "plan sat | reached |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for spec_name in args.spec:
        spec = load_spec(ROOT / "specs" / f"{spec_name}.stl")
        compiled = compile_spec(spec)
        length, interval = spec.plan.length, spec.plan.interval
        for planner in args.planner:
            directory = resolve_planner_checkpoint(spec, env, planner, args.checkpoint)
            config, weights, _ = load_planner(directory, spec, env)
            plan_one = jax.jit(lambda w, s: plan_waypoints(w, s, env, params, config, length))
            plan_all = jax.jit(jax.vmap(plan_one, in_axes=(None, 0)))
            for n_agents in args.n:
                episodes = planning_episodes(env, params, n_agents, seeds)
                waypoints = plan_all(weights, episodes)
                first = jax.tree.map(lambda a: a[0], episodes)
                timed = time_warm(plan_one, weights, first, repeats=50)
                rollout = simulate(env, params, episodes, waypoints, interval, controller,
                                   controller_weights, FollowConfig())
                outcome = agent_outcomes(rollout.final, compiled)
                summary = summarize(outcome)
                plan_sat = float(jnp.mean(compiled.robustness(waypoints) >= 0))
                reached = float(jnp.mean(rollout.final.reach_step[..., -1] >= 0))
                ttr = "-" if summary.ttr is None else f"{summary.ttr:.0f}"
                print(f"| {spec_name} | {planner} | {n_agents} | {summary.finish_rate:.3f} | "
                      f"{summary.safety_rate:.3f} | {summary.success_rate:.3f} | {ttr} | "
                      f"{timed.mean_s * 1e3:.2f} | {plan_sat:.3f} | {reached:.3f} |",
                      flush=True)


if __name__ == "__main__":
    main()
