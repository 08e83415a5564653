#!/usr/bin/env python3
"""The controller's goal-reaching test over a grid: `mastl eval-controller` per cell, one CSV.

    python bench/controller.py --env di dubins si --n 8 32 --seeds 20 \
        --controller gcbf+ nominal --csv bench/eval/controller.csv

Each cell (env, N, seeds, controller) runs `mastl eval-controller --json` with its defaults
(area 4 sqrt(N/8), 8 (N/8) obstacles, the env's detour default) and becomes a CSV row with
its wall time. Cells already in the CSV are kept and not run again, so an interrupted grid
resumes; rows are written after every cell.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

from tables import markdown, write_csv

MASTL = Path(sys.executable).parent / "mastl"
HEADER = ["env", "controller", "detour", "n", "area", "obstacles", "seeds", "max_steps",
          "safety_rate", "finish_rate", "success_rate", "wall_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", nargs="+", default=["di", "dubins", "si"])
    parser.add_argument("--n", nargs="+", type=int, default=[8])
    parser.add_argument("--seeds", nargs="+", type=int, default=[20])
    parser.add_argument("--controller", nargs="+", default=["gcbf+"])
    parser.add_argument("--csv", metavar="OUT.csv", required=True)
    args = parser.parse_args()
    rows = []
    if Path(args.csv).exists():
        with open(args.csv, newline="") as handle:
            rows = [list(row.values()) for row in csv.DictReader(handle)]
    done = {(row[0], row[1], row[3], row[6]) for row in rows}
    for env in args.env:
        for n in args.n:
            for seeds in args.seeds:
                for controller in args.controller:
                    if (env, controller, str(n), str(seeds)) in done:
                        continue
                    began = time.perf_counter()
                    output = subprocess.run(
                        [str(MASTL), "eval-controller", "--env", env, "--n", str(n), "--seeds",
                         str(seeds), "--controller", controller, "--json"],
                        check=True, capture_output=True, text=True).stdout
                    wall = time.perf_counter() - began
                    result = json.loads(output)
                    rows.append([result["env"], result["controller"], str(result["detour"]),
                                 str(n), f"{result['area']:g}", str(result["obstacles"]),
                                 str(seeds), str(result["max_steps"]),
                                 *(f"{result[k]:.3f}" for k in HEADER[8:11]), f"{wall:.0f}"])
                    write_csv(args.csv, HEADER, rows)
                    print(f"{env} N = {n} {controller}: {wall:.0f} s", file=sys.stderr)
    print(markdown(HEADER, rows), end="")


if __name__ == "__main__":
    main()
