"""`mastl eval` results as markdown, ours beside the paper's; and RESULTS.md's tables rebuilt.

    .venv/bin/python bench/eval_table.py results/dubins-learned/summary.csv
    .venv/bin/python bench/eval_table.py --results bench/RESULTS.md [--check]

With summary CSVs: a table per metric (success, finish, safety, ttr, planning time), a row
per (spec, N), a column per planner. With --results: every table marked in the document (see
bench/tables.py) is rebuilt from the CSV its marker names; --check changes nothing and exits
1 if a table is out of date.
"""

from __future__ import annotations

import argparse
import sys

from tables import eval_table, regenerate

from mastl_cli.io.atomic import atomic_output

METRICS = (("success_rate", "success %"), ("finish_rate", "finish %"),
           ("safety_rate", "safety %"), ("ttr", "ttr (steps)"),
           ("planning_time_s", "planning time (ms)"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("summaries", nargs="*", metavar="SUMMARY.csv")
    parser.add_argument("--results", metavar="RESULTS.md")
    parser.add_argument("--check", action="store_true")
    args = parser.parse_args()
    if args.results:
        with open(args.results) as handle:
            text = handle.read()
        updated, changed = regenerate(text)
        for source in changed:
            print(f"{'out of date' if args.check else 'rebuilt'}: {source}")
        if args.check:
            sys.exit(1 if changed else 0)
        if changed:
            with atomic_output(args.results) as handle:
                handle.write(updated)
        return
    for metric, title in METRICS:
        note = "; n/c: the paper exceeds our horizon 5kT" if metric == "ttr" else ""
        print(f"\n{title}, ours / paper (mean over episodes{note}):\n")
        print(eval_table(metric, *args.summaries), end="")


if __name__ == "__main__":
    main()
