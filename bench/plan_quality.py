"""Plans alone, before any robot moves: plan_satisfied_rate, plan_length_m and outside_rate
of learned planners with and without test-time refinement (issue H).

    .venv/bin/python bench/plan_quality.py --planner-root DIR --spec specs/seq.stl ... \
        [--n 8 32] [--refine 0 50] [--seeds 10] [--csv OUT.csv]

For each spec, N and refinement: the episodes of seeds 0..S-1 (as `mastl plan --seed S` and
`mastl eval` draw them), planned in one vmapped call by DIR/SPEC/ENV/gnn-ode (default: the
shipped planners) refined by STEPS Adam steps (`mastl plan --refine`), and measured by
mastl_cli.planning.measures. No closed loop: a table of many specs takes seconds per cell.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np
from tables import markdown, write_csv

from mastl_cli.dsl import load_spec
from mastl_cli.envs import get_env
from mastl_cli.planning.checkpoints import load_learned_planner
from mastl_cli.planning.episodes import planning_episodes, planning_params
from mastl_cli.planning.measures import plan_measures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", type=Path, action="append", required=True)
    parser.add_argument("--planner-root", type=Path)
    parser.add_argument("--env", default="dubins")
    parser.add_argument("--n", type=int, nargs="+", default=[8, 32])
    parser.add_argument("--refine", type=int, nargs="+", default=[0, 50])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--csv", metavar="OUT.csv")
    args = parser.parse_args()
    env = get_env(args.env)
    params = planning_params(env, 0)
    header = ["spec", "N"] + [f"{what} refine {r}" for r in args.refine
                              for what in ("plans ok", "length (m)", "outside")]
    rows = []
    for path in args.spec:
        spec = load_spec(path)
        checkpoint = (None if args.planner_root is None
                      else args.planner_root / path.stem / env.name / "gnn-ode")
        for n in args.n:
            episodes = planning_episodes(env, params, n, list(range(args.seeds)))
            row = [path.stem, str(n)]
            for refine in args.refine:
                plan, weights = load_learned_planner(spec, env, params, "gnn-ode",
                                                     checkpoint, refine)
                waypoints = jax.jit(jax.vmap(plan, in_axes=(None, 0)))(weights, episodes)
                measures = plan_measures(spec, waypoints, params.area_size)
                row += [f"{float(np.mean(measures.satisfied_rate)):.3f}",
                        f"{float(np.mean(measures.length_m)):.1f}",
                        f"{float(np.mean(measures.outside_rate)):.3f}"]
            rows.append(row)
            print(" ".join(row), flush=True)
    print(markdown(header, rows), end="")
    if args.csv:
        write_csv(args.csv, header, rows)


if __name__ == "__main__":
    main()
