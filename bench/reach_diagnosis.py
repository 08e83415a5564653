"""Why agents of a shipped learned planner do not finish: plan, reach trace and stuck waypoints.

    .venv/bin/python bench/reach_diagnosis.py seq [--planner gnn-ode] [--n 8] [--seeds 30] \
        [--controller gcbf+|nominal]

Plans the episodes of seeds 0..S-1 (those of `mastl eval`) with the shipped DubinsCar planner,
runs them with the shipped GCBF+ controller to the horizon 5 k T, and prints, over
(episode, agent) pairs: the share of plans that satisfy the spec; of agents that reached every
waypoint; of those that did but fail the spec at their reach positions (and how many of these
had a satisfying plan); at which waypoint the others are stuck, and how many of those have a
finished (parked) agent within 0.2 m of that waypoint; how the share that reached every
waypoint but fail the spec varies with the plan's own robustness; and how well the
straight-line entry points (mastl_cli.planning.losses.entry_points, the "reach" trace) model
the real reach positions. `--controller nominal` runs the same plans without collision
avoidance: what is left is down to the plans and the dynamics alone.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from mastl_cli.control import resolve_controller
from mastl_cli.dsl import load_spec
from mastl_cli.envs import get_env
from mastl_cli.planning.checkpoints import load_learned_planner
from mastl_cli.planning.episodes import planning_episodes, planning_params
from mastl_cli.planning.losses import entry_points
from mastl_cli.sim import FollowConfig, agent_outcomes, simulate
from mastl_cli.stl import compile_spec


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("spec")
    parser.add_argument("--planner", default="gnn-ode")
    parser.add_argument("--n", type=int, default=8)
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--controller", default="gcbf+", choices=("gcbf+", "nominal"))
    args = parser.parse_args()
    env = get_env("dubins")
    controller, controller_weights, _ = resolve_controller(args.controller, env)
    spec = load_spec(f"specs/{args.spec}.stl")
    compiled = compile_spec(spec)
    params = planning_params(env)
    plan_one, weights = load_learned_planner(spec, env, params, args.planner, None)
    episodes = planning_episodes(env, params, args.n, list(range(args.seeds)))
    waypoints = jax.jit(jax.vmap(plan_one, in_axes=(None, 0)))(weights, episodes)
    follow = FollowConfig()
    rollout = simulate(env, params, episodes, waypoints, spec.plan.interval, controller,
                       controller_weights, follow)
    outcome = agent_outcomes(rollout.final, compiled)

    plan_sat = np.asarray(compiled.robustness(waypoints)) >= 0
    reached = np.asarray(rollout.final.reach_step[..., -1] >= 0)
    reach_sat = np.asarray(outcome.robustness) >= 0
    missed = reached & ~reach_sat
    n_waypoints = spec.plan.length + 1
    target = np.asarray(rollout.final.target)
    stuck = np.bincount(target[~reached], minlength=n_waypoints)
    finished_agents = target >= n_waypoints
    rows = np.arange(target.shape[0])[:, None], np.arange(target.shape[1])[None]
    heading_to = np.asarray(waypoints)[rows + (np.minimum(target, n_waypoints - 1),)]
    positions = np.asarray(rollout.final.env.agents[..., :2])
    parked_on = ((np.linalg.norm(heading_to[:, :, None] - positions[:, None], axis=-1) < 0.2)
                 & finished_agents[:, None, :]).any(-1)
    plan_robustness = np.asarray(compiled.robustness(waypoints))
    entries = entry_points(episodes.agents[..., :2], waypoints, follow.goal_radius)
    entry_sat = np.asarray(compiled.robustness(entries)) >= 0
    error = np.linalg.norm(np.asarray(entries) - np.asarray(rollout.final.reach_position),
                           axis=-1)[reached]

    print(f"{args.spec} {args.planner} N={args.n}, seeds 0-{args.seeds - 1}, "
          f"{reached.size} agents")
    print(f"plans satisfy the spec      {plan_sat.mean():.3f}")
    print(f"reached every waypoint      {reached.mean():.3f}")
    print(f"finished                    {np.asarray(outcome.finished).mean():.3f}")
    print(f"reached, spec fails there   {missed.mean():.3f} "
          f"(with a satisfying plan {(missed & plan_sat).mean():.3f})")
    print("not reached, by waypoint heading to: "
          + ", ".join(f"{t}: {c}" for t, c in enumerate(stuck) if c))
    if (~reached).any():
        print(f"not reached, with a parked agent within 0.2 m of that waypoint "
              f"{parked_on[~reached].mean():.3f}")
    bins = [-np.inf, 0.0, 0.1, 0.2, 0.3, np.inf]
    shares = []
    for low, high in zip(bins[:-1], bins[1:]):
        band = reached & (plan_robustness >= low) & (plan_robustness < high)
        if band.any():
            shares.append(f"[{low:g}, {high:g}): {missed[band].mean():.3f} of {band.sum()}")
    print("reached, spec fails there, by plan robustness: " + "; ".join(shares))
    if reached.any():
        agree = (entry_sat == reach_sat)[reached].mean()
        print(f"entry model agrees with the reach outcome {agree:.3f}; entry point to real "
              f"reach position: median {np.median(error):.3f} m, "
              f"90 % {np.quantile(error, 0.9):.3f} m")


if __name__ == "__main__":
    main()
