"""Several `mastl eval` summary.csv files side by side, for one planner and metric, beside
the paper's bar (the better of tab:rebuttal-perf and tab:dubins-spec-v-n-results per cell).

    .venv/bin/python bench/compare_runs.py --planner gnn-ode --metric success_rate \
        "gcbf+, stop=bench/eval/dubins-learned-summary.csv" \
        "gcbf+, yield=bench/eval/dubins-learned-yield-summary.csv"

Each run is LABEL=PATH. Prints a markdown table with a row per (spec, N) and a last row with
each run's mean over the cells.
"""

from __future__ import annotations

import argparse

from tables import compare_table


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("runs", nargs="+", metavar="LABEL=PATH")
    parser.add_argument("--planner", default="gnn-ode")
    parser.add_argument("--metric", default="success_rate")
    args = parser.parse_args()
    print(f"{args.metric} %, {args.planner} (mean over episodes)\n")
    print(compare_table(args.metric, args.planner, *args.runs), end="")


if __name__ == "__main__":
    main()
