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
import csv

from mastl_cli.io.paper_tables import load_paper_results

BAR_TABLES = ("tab:rebuttal-perf", "tab:dubins-spec-v-n-results")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("runs", nargs="+", metavar="LABEL=PATH")
    parser.add_argument("--planner", default="gnn-ode")
    parser.add_argument("--metric", default="success_rate")
    args = parser.parse_args()
    runs = {}
    for run in args.runs:
        label, _, path = run.partition("=")
        runs[label] = {(row["spec"], int(row["n"])): float(row[f"{args.metric}_mean"])
                       for row in csv.DictReader(open(path)) if row["planner"] == args.planner}
    papers = [load_paper_results(table) for table in BAR_TABLES]
    cells = sorted(set().union(*runs.values()))
    print(f"{args.metric} %, {args.planner} (mean over episodes)\n")
    print("| spec | N | " + " | ".join(runs) + " | paper's bar |")
    print("|---|---|" + "---|" * (len(runs) + 1))
    for spec, n in cells:
        published = [paper[(spec, "dubins", n, args.planner, args.metric)].mean
                     for paper in papers if (spec, "dubins", n, args.planner, args.metric)
                     in paper]
        bar = f"{100 * max(published):.1f}" if published else "-"
        values = [f"{100 * run[(spec, n)]:.1f}" if (spec, n) in run else "-"
                  for run in runs.values()]
        print(f"| {spec} | {n} | " + " | ".join(values) + f" | {bar} |")
    means = [f"{100 * sum(run.values()) / len(run):.1f}" if len(run) == len(cells) else "-"
             for run in runs.values()]
    print("| mean | | " + " | ".join(means) + " | |")


if __name__ == "__main__":
    main()
