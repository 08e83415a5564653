"""A `mastl eval` summary.csv as markdown tables, ours beside the paper's (for README/RESULTS).

    .venv/bin/python bench/eval_table.py results/dubins-learned/summary.csv
"""

from __future__ import annotations

import csv
import sys

from mastl_cli.io.paper_tables import load_paper_results

METRICS = (("success_rate", "success %"), ("finish_rate", "finish %"),
           ("safety_rate", "safety %"), ("ttr", "ttr (steps)"),
           ("planning_time_s", "planning time (ms)"))
HORIZON = {"seq": 1500, "cover": 1500, "loop": 3000, "branch": 1000, "signal": 3000}  # 5 k T


def show(metric: str, value: float | None) -> str:
    if value is None:
        return "-"
    if metric.endswith("_rate"):
        return f"{100 * value:.1f}"
    if metric == "planning_time_s":
        return f"{1e3 * value:.2f}"
    return f"{value:.0f}"


def main() -> None:
    rows = list(csv.DictReader(open(sys.argv[1])))
    paper = load_paper_results()
    planners = list(dict.fromkeys(r["planner"] for r in rows))
    cells = {(r["spec"], int(r["n"]), r["planner"]): r for r in rows}
    keys = list(dict.fromkeys((r["spec"], int(r["n"])) for r in rows))
    for metric, title in METRICS:
        print(f"\n{title}, ours / paper (mean over episodes{'' if metric != 'ttr' else '; n/c: the paper exceeds our horizon 5kT'}):\n")
        print("| spec | N | " + " | ".join(planners) + " |")
        print("|---|---|" + "---|" * len(planners))
        for spec, n in keys:
            texts = []
            for planner in planners:
                row = cells.get((spec, n, planner))
                value = row.get(f"{metric}_mean") if row else None
                ours = show(metric, float(value)) if value not in (None, "") else "-"
                published = paper.get((spec, "dubins", n, planner, metric))
                if published is not None:
                    theirs = show(metric, published.mean)
                    if metric == "ttr" and published.mean > HORIZON.get(spec, float("inf")):
                        theirs += " n/c"
                    ours += f" / {theirs}"
                texts.append(ours)
            print(f"| {spec} | {n} | " + " | ".join(texts) + " |")


if __name__ == "__main__":
    main()
