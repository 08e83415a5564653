#!/usr/bin/env python3
"""MILP planner (STLPY on HiGHS): solve time per agent and planning time per episode.

    python bench/milp.py [--specs seq cover loop branch signal] [--time-limit 10] [--threads 1]
                         [--seeds 1] [--csv OUT.csv] [--sizes-csv OUT.csv]

For each spec and seed, 32 starts are drawn uniform in [0, 4]^2 and each agent's MILP is
solved once, cold, from its own start (the program is built once per spec; that build time
is shown apart). Agents are independent, so the episode with N = 8, 16 or 32 agents is the
first N of these starts and its planning time is the sum of their solve times, as the paper
timed STLPY; the table averages over seeds. `shared` is STLPY(S): one solve from the first
region's centre, whatever N. Beside them, the paper's STLPY planning times (Gurobi).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy
from tables import markdown, write_csv

from mastl_cli.dsl import load_spec
from mastl_cli.planning.milp import MilpConfig, encode_spec, plan_milp_shared, solve_agent

SPECS = Path(__file__).resolve().parent.parent / "specs"
AGENTS = (8, 16, 32)
PAPER_STLPY_S = {  # planning time for N = 8 / 16 / 32, Gurobi
    "seq": (3.5, 7.0, 13.6), "cover": (10.4, 20.1, 40.2), "loop": (26.2, 52.8, 111.6),
    "branch": (22.5, 43.8, 87.9), "signal": (13.6, 24.0, 48.0),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--specs", nargs="+", default=list(PAPER_STLPY_S))
    parser.add_argument("--time-limit", type=float, default=10.0,
                        help="HiGHS time limit per agent, seconds")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--csv", metavar="OUT.csv", help="also write the table as CSV")
    parser.add_argument("--sizes-csv", metavar="OUT.csv",
                        help="write each spec's program size as CSV")
    args = parser.parse_args()
    config = dataclasses.replace(MilpConfig(), time_limit_s=args.time_limit,
                                 threads=args.threads)
    print(f"scipy {scipy.__version__} milp (HiGHS), time limit {args.time_limit:g} s per agent, "
          f"{args.threads} thread(s), {args.seeds} seed(s), margin from region scale "
          f"{config.region_scale}",
          file=sys.stderr)
    header = ["spec", "N", "mean solve per agent (s)", "planning per episode (s)",
              "not optimal", "shared (s)", "paper STLPY (s)"]
    size_header = ["spec", "rows", "columns", "binaries", "largest M", "build (s)",
                   "not optimal"]
    rows, sizes = [], []
    for name in args.specs:
        spec = load_spec(SPECS / f"{name}.stl")
        began = time.perf_counter()
        encoding = encode_spec(spec, config)
        encode_time = time.perf_counter() - began
        times = np.zeros((args.seeds, max(AGENTS)))
        statuses = [[""] * max(AGENTS) for _ in range(args.seeds)]
        for seed in range(args.seeds):
            starts = np.random.default_rng(seed).uniform(0.0, 4.0, size=(max(AGENTS), 2))
            for i, start in enumerate(starts):
                solution = solve_agent(encoding, start, config)
                times[seed, i] = solution.solve_time_s
                statuses[seed][i] = solution.status
                print(f"{name} seed {seed} agent {i}: {solution.status}, rho {solution.rho:.4f},"
                      f" {solution.solve_time_s:.2f} s", file=sys.stderr, flush=True)
        shared = plan_milp_shared(spec, max(AGENTS), config)
        for column, n_agents in enumerate(AGENTS):
            counts = collections.Counter(st for row in statuses for st in row[:n_agents])
            not_optimal = sum(v for k, v in counts.items() if k != "optimal")
            rows.append([name, str(n_agents), f"{times[:, :n_agents].mean():.2f}",
                         f"{statistics.mean(times[:, :n_agents].sum(axis=1)):.1f}",
                         f"{not_optimal}/{n_agents * args.seeds}",
                         f"{shared.planning_time_s:.2f} ({shared.status[0]})",
                         f"{PAPER_STLPY_S[name][column]}"])
        others = collections.Counter(st for row in statuses for st in row if st != "optimal")
        sizes.append([name, str(encoding.matrix.shape[0]), str(encoding.matrix.shape[1]),
                      str(encoding.n_binaries), f"{encoding.big_m:g}", f"{encode_time:.3f}",
                      " ".join(f"{k} {v}" for k, v in sorted(others.items())) or "none"])
    print(markdown(header, rows))
    print(markdown(size_header, sizes), end="")
    if args.csv:
        write_csv(args.csv, header, rows)
    if args.sizes_csv:
        write_csv(args.sizes_csv, size_header, sizes)


if __name__ == "__main__":
    main()
