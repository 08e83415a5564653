#!/usr/bin/env python3
"""Warm planning time of the shipped learned planners, as `mastl plan` measures it.

    python bench/planning_time.py [--env dubins] [--n 8 32 128] [--refine 0 50] [--seeds 5]
        [--spec FILE.stl ...] [--planner-root DIR] [--csv OUT.csv]

For each spec (the five shipped ones, or each --spec file), N, learned planner and
refinement (`mastl plan --refine STEPS`): one episode per seed (planning_episode, as `mastl
plan --seed S`), the plan compiled once, then timed warm 20 times to block_until_ready
(planning.timing.time_warm, whose mean is the plan JSON's planning_time_s). The table gives
the median over seeds of each seed's median call, in milliseconds: on this shared VM a few
slow calls moved the means by a third (bench/notes/2026-12-24-refine-length.md).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from tables import markdown, write_csv

from mastl_cli.dsl import load_spec
from mastl_cli.envs import get_env
from mastl_cli.planning.checkpoints import load_learned_planner
from mastl_cli.planning.episodes import planning_episode, planning_params
from mastl_cli.planning.timing import time_warm

SPECS = ("seq", "cover", "loop", "branch", "signal")
ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="dubins")
    parser.add_argument("--n", type=int, nargs="+", default=[32])
    parser.add_argument("--refine", type=int, nargs="+", default=[0],
                        help="refinement steps (0: the network's plan alone)")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--planner", nargs="+", default=["gnn-ode", "ode"])
    parser.add_argument("--csv", metavar="OUT.csv", help="also write the table as CSV")
    parser.add_argument("--spec", type=Path, action="append",
                        help="a spec file to time instead of the five (repeatable; its "
                             "planner from --planner-root DIR/STEM/ENV/PLANNER)")
    parser.add_argument("--planner-root", type=Path,
                        help="planners from DIR/SPEC/ENV/PLANNER (default: the shipped ones)")
    args = parser.parse_args()
    env = get_env(args.env)
    params = planning_params(env, 0)
    columns = [(planner, refine) for planner in args.planner for refine in args.refine]
    header = ["spec", "N", *(f"{planner}{f' refine {refine}' if refine else ''} (ms)"
                             for planner, refine in columns)]
    rows = []
    paths = args.spec or [ROOT / "specs" / f"{name}.stl" for name in SPECS]
    for path in paths:
        name = path.stem
        spec = load_spec(path)
        for n in args.n:
            row = [name, str(n)]
            for planner, refine in columns:
                checkpoint = (None if args.planner_root is None
                              else args.planner_root / name / env.name / planner)
                plan, weights = load_learned_planner(spec, env, params, planner, checkpoint,
                                                     refine)
                medians = [time_warm(plan, weights,
                                     planning_episode(env, params, n, seed)).median_s
                           for seed in range(args.seeds)]
                row.append(f"{1e3 * statistics.median(medians):.2f}")
                print(f"{name} N={n} {header[len(row) - 1]}: {row[-1]}", file=sys.stderr,
                      flush=True)
            rows.append(row)
    print(markdown(header, rows), end="")
    if args.csv:
        write_csv(args.csv, header, rows)


if __name__ == "__main__":
    main()
