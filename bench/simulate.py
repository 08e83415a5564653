#!/usr/bin/env python3
"""Closed-loop speed: agent-steps per second with a controller.

    python bench/simulate.py [--env si] [--controller nominal ...] [--agents 8 32 128 512 1024]
                             [--seeds 1 30] [--obstacles none scaled] [--interval K]
                             [--csv OUT.csv]

One plan step pattern for everyone: 16 waypoints (T = 15, k = 20, horizon 5 k T = 1500 steps,
as for specs/seq.stl; --interval sets k, for shorter runs of the learned controllers), a
random walk from each agent's start. The area grows with N so the
density stays that of the paper's 8 agents in a 4 x 4 area; `--obstacles scaled` adds N
obstacles (eval-controller's default density), `none` none. --controller takes the CLI's
kinds with their defaults (gcbf+: the shipped checkpoint, the env's detour). Times are warm
(compiled once) medians of --repeats runs of the whole `simulate` call, ending in
block_until_ready.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import time

import jax
import jax.numpy as jnp
from tables import markdown, write_csv

from mastl_cli.control import CONTROLLERS, resolve_controller
from mastl_cli.envs import get_env
from mastl_cli.sim import FollowConfig, simulate

PLAN_LENGTH, INTERVAL = 15, 20


def episodes(env, params, n_agents: int, n_seeds: int):
    keys = jax.random.split(jax.random.PRNGKey(0), n_seeds)
    starts = jax.vmap(lambda key: env.reset(key, params, n_agents))(keys)
    steps = jax.random.uniform(jax.random.PRNGKey(1), (n_seeds, n_agents, PLAN_LENGTH + 1, 2),
                               minval=-0.6, maxval=0.6)
    waypoints = jnp.clip(starts.agents[:, :, None, :2] + jnp.cumsum(steps, axis=2), 0.0,
                         params.area_size)
    return starts, waypoints


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="si")
    parser.add_argument("--controller", nargs="+", default=["nominal"], choices=CONTROLLERS)
    parser.add_argument("--obstacles", nargs="+", default=["none"], choices=["none", "scaled"])
    parser.add_argument("--interval", type=int, default=INTERVAL, help="k, steps per waypoint")
    parser.add_argument("--agents", type=int, nargs="+", default=[8, 32, 128, 512, 1024])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 30])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--csv", metavar="OUT.csv", help="also write the table as CSV")
    args = parser.parse_args()
    env = get_env(args.env)
    config = FollowConfig()
    run_steps = config.horizon(PLAN_LENGTH, args.interval) + 1
    print(f"env {args.env}, {run_steps} steps per episode, {jax.device_count()} "
          f"device(s): {jax.devices()[0].device_kind}", file=sys.stderr)
    header = ["controller", "obstacles", "N", "seeds", "area", "wall (s)", "agent-steps/s",
              "us per agent-step"]
    rows = []
    for name in args.controller:
        controller, weights, kind = resolve_controller(name, env)
        for obstacles in args.obstacles:
            for n_seeds in args.seeds:
                for n_agents in args.agents:
                    rows.append(measure(env, controller, weights, kind, config, args.interval,
                                        obstacles, n_agents, n_seeds, run_steps,
                                        args.repeats))
    print(markdown(header, rows), end="")
    if args.csv:
        write_csv(args.csv, header, rows)


def measure(env, controller, weights, kind, config, interval, obstacles, n_agents, n_seeds,
            run_steps, repeats):
    area = 4.0 * math.sqrt(max(n_agents, 8) / 8)
    params = dataclasses.replace(env.params, area_size=area,
                                 n_obstacles=n_agents if obstacles == "scaled" else 0)
    starts, waypoints = episodes(env, params, n_agents, n_seeds)

    def run():
        rollout = simulate(env, params, starts, waypoints, interval, controller, weights,
                           config=config)
        jax.block_until_ready(rollout.final)

    run()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    wall = statistics.median(times)
    agent_steps = n_agents * n_seeds * run_steps
    print(f"{kind}, {obstacles} obstacles, N = {n_agents}, {n_seeds} seeds: {wall:.3f} s",
          file=sys.stderr, flush=True)
    return [kind, obstacles, str(n_agents), str(n_seeds), f"{area:.1f}", f"{wall:.3f}",
            f"{agent_steps / wall:.3g}", f"{1e6 * wall / agent_steps:.3f}"]


if __name__ == "__main__":
    main()
