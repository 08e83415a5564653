"""Issue L's table: a team with two tasks (specs/crews.stl) planned by one team planner,
beside the same specs planned by separately trained planners, per sub-team.

    .venv/bin/python bench/crews_table.py EVEN/summary.csv SPLIT/summary.csv \
        --csv bench/eval/crews-dubins.csv

The summaries are `mastl eval --spec specs/crews.stl` runs (the even split, and a 1:3 split
by --team), with the team's planners and --separate-planners rows; the CSV has a row per
split, N and sub-team, success and plan satisfaction in percent and planning time in ms per
planner. Each summary may be given as LABEL=PATH, and --key names the label's column: the
held-out team files' table is

    .venv/bin/python bench/crews_table.py --key file NAME=RUN/summary.csv ... --csv OUT.csv
"""

from __future__ import annotations

import argparse
import csv

from tables import markdown, write_csv

DEFAULT_LABELS = ("even", "1:3")


def labelled(arguments: list[str]) -> list[tuple[str, str]]:
    """(label, path) of each LABEL=PATH or PATH argument; bare paths take DEFAULT_LABELS."""
    defaults = iter(DEFAULT_LABELS)
    return [tuple(a.split("=", 1)) if "=" in a else (next(defaults, a), a) for a in arguments]


def rows(runs: list[tuple[str, str]], key: str = "split") -> list[list[str]]:
    table: dict[tuple[str, int, str], dict[str, str]] = {}
    order = [label for label, _ in runs]
    for split, path in runs:
        with open(path, newline="") as handle:
            for row in csv.DictReader(handle):
                cell = table.setdefault((split, int(row["n"]), row["subteam"]), {})
                planner = row["planner"]
                cell[planner] = (f"{100 * float(row['success_rate_mean']):.1f} / "
                                 f"{100 * float(row['plan_satisfied_rate_mean']):.1f} / "
                                 f"{1000 * float(row['planning_time_s_mean']):.1f}")
                cell["team"] = row["team"]
    planners = sorted({p for cell in table.values() for p in cell if p != "team"})
    return [[key, "N", "subteam", "team",
             *(f"{p} success % / plans ok % / ms" for p in planners)]] + [
        [split, str(n), subteam, cell["team"], *(cell.get(p, "-") for p in planners)]
        for (split, n, subteam), cell in sorted(
            table.items(), key=lambda item: (order.index(item[0][0]), item[0][1],
                                             item[0][2] != "all", item[0][2]))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("summaries", nargs="+", metavar="[LABEL=]SUMMARY.csv",
                        help="bare paths are labelled even and 1:3, in that order")
    parser.add_argument("--key", default="split", help="the label column's name")
    parser.add_argument("--csv", metavar="OUT.csv")
    args = parser.parse_args()
    header, *body = rows(labelled(args.summaries), args.key)
    if args.csv:
        write_csv(args.csv, header, body)
    print(markdown(header, body))


if __name__ == "__main__":
    main()
