#!/usr/bin/env python3
"""The controller's goal-reaching and crowd tests over a grid: `mastl eval-controller` per
cell, one CSV.

    python bench/controller.py --env di dubins si --n 8 32 --seeds 20 \
        --controller gcbf+ nominal --csv bench/eval/controller.csv
    python bench/controller.py --env dubins --n 8 16 32 64 --seeds 20 --area 4 --obstacles 0 \
        --goals regions --controller gcbf+ cbf-qp nominal \
        --checkpoint "gcbf+ (2026-12-12)=old/dubins" --csv bench/eval/controller-crowd.csv

Each cell (env, N, seeds, controller, goals, detour_agents) runs `mastl eval-controller
--json` with its defaults (area 4 sqrt(N/8), 8 (N/8) obstacles, random goals, the env's detour
default) unless --area, --obstacles, --goals or --detour-agents say otherwise, and becomes a
CSV row with its wall time. --checkpoint LABEL=DIR adds gcbf+ with the checkpoint DIR (DIR may
hold ENV: it is formatted with the env), named LABEL in the controller column. Cells already
in the CSV are kept and not run again, so an interrupted grid resumes; rows are written after
every cell.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from tables import markdown, read_rows, write_csv

MASTL = Path(sys.executable).parent / "mastl"
KEYS = ["env", "controller", "detour", "detour_agents", "goals", "n", "area", "obstacles",
        "seeds", "max_steps"]
RATES = ["safety_rate", "finish_rate", "success_rate", "finish_ever_rate", "deadlock_rate",
         "min_distance_p5"]
HEADER = KEYS + RATES + ["wall_s"]


def _cell(env: str, n: int, seeds: int, controller: str, checkpoint: str | None,
          args) -> dict[str, str]:
    command = [str(MASTL), "eval-controller", "--env", env, "--n", str(n), "--seeds",
               str(seeds), "--goals", args.goals, "--json"]
    if checkpoint is None:
        command += ["--controller", controller]
    else:
        command += ["--controller", "gcbf+", "--controller-checkpoint",
                    checkpoint.replace("ENV", env)]
    for option, value in (("--area", args.area), ("--obstacles", args.obstacles)):
        if value is not None:
            command += [option, str(value)]
    if args.detour_agents is not None:
        command.append("--detour-agents" if args.detour_agents == "on" else "--no-detour-agents")
    began = time.perf_counter()
    result = json.loads(subprocess.run(command, check=True, capture_output=True,
                                       text=True).stdout)
    wall = time.perf_counter() - began
    row = {key: str(result[key]) for key in KEYS if key not in ("area", "controller")}
    row.update(controller=controller, area=f"{result['area']:g}")
    row.update({key: "-" if result[key] is None else f"{result[key]:.3f}" for key in RATES})
    row["wall_s"] = f"{wall:.0f}"
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", nargs="+", default=["di", "dubins", "si"])
    parser.add_argument("--n", nargs="+", type=int, default=[8])
    parser.add_argument("--seeds", nargs="+", type=int, default=[20])
    parser.add_argument("--controller", nargs="*", default=["gcbf+"])
    parser.add_argument("--checkpoint", nargs="*", default=[], metavar="LABEL=DIR")
    parser.add_argument("--goals", default="random", choices=["random", "regions"])
    parser.add_argument("--area", type=float)
    parser.add_argument("--obstacles", type=int)
    parser.add_argument("--detour-agents", choices=["on", "off"],
                        help="default: eval-controller's (on for the learned kinds)")
    parser.add_argument("--csv", metavar="OUT.csv", required=True)
    args = parser.parse_args()
    # rows of CSVs written before a column existed read it as "-" (goals: random)
    before = {"goals": "random", "detour_agents": "False"}
    rows = ([{key: row.get(key) or before.get(key, "-") for key in HEADER}
             for row in read_rows(args.csv)] if Path(args.csv).exists() else [])
    runs = [(name, None) for name in args.controller]
    runs += [tuple(item.split("=", 1)) for item in args.checkpoint]
    agents = {"on": "True", "off": "False"}.get(args.detour_agents)
    for env in args.env:
        for n in args.n:
            for seeds in args.seeds:
                for controller, checkpoint in runs:
                    cell = {"env": env, "controller": controller, "goals": args.goals,
                            "n": str(n), "seeds": str(seeds)}
                    if any(all(r[k] == v for k, v in cell.items())
                           and agents in (None, r["detour_agents"]) for r in rows):
                        continue
                    row = _cell(env, n, seeds, controller, checkpoint, args)
                    rows.append(row)
                    write_csv(args.csv, HEADER, [[r[k] for k in HEADER] for r in rows])
                    print(f"{env} N = {n} {controller}: {row['wall_s']} s", file=sys.stderr)
    print(markdown(HEADER, [[r[k] for k in HEADER] for r in rows]), end="")


if __name__ == "__main__":
    main()
