"""Issue L's table: a team with two tasks (specs/crews.stl) planned by one team planner,
beside the same specs planned by separately trained planners, per sub-team.

    .venv/bin/python bench/crews_table.py EVEN/summary.csv SPLIT/summary.csv \
        --csv bench/eval/crews-dubins.csv

The summaries are `mastl eval --spec specs/crews.stl` runs (the even split, and a 1:3 split
by --team), with the team's planners and --separate-planners rows; the CSV has a row per
split, N and sub-team, success and plan satisfaction in percent and planning time in ms per
planner.
"""

from __future__ import annotations

import argparse
import csv

from tables import markdown, write_csv


def rows(paths: list[str]) -> list[list[str]]:
    table: dict[tuple[str, int, str], dict[str, str]] = {}
    for split, path in zip(("even", "1:3"), paths):
        with open(path, newline="") as handle:
            for row in csv.DictReader(handle):
                cell = table.setdefault((split, int(row["n"]), row["subteam"]), {})
                planner = row["planner"]
                cell[planner] = (f"{100 * float(row['success_rate_mean']):.1f} / "
                                 f"{100 * float(row['plan_satisfied_rate_mean']):.1f} / "
                                 f"{1000 * float(row['planning_time_s_mean']):.1f}")
                cell["team"] = row["team"]
    planners = sorted({p for cell in table.values() for p in cell if p != "team"})
    return [["split", "N", "subteam", "team",
             *(f"{p} success % / plans ok % / ms" for p in planners)]] + [
        [split, str(n), subteam, cell["team"], *(cell.get(p, "-") for p in planners)]
        for (split, n, subteam), cell in sorted(
            table.items(), key=lambda item: (item[0][0] != "even", item[0][1],
                                             item[0][2] != "all", item[0][2]))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("even", metavar="EVEN/summary.csv")
    parser.add_argument("split", metavar="SPLIT/summary.csv")
    parser.add_argument("--csv", metavar="OUT.csv")
    args = parser.parse_args()
    header, *body = rows([args.even, args.split])
    if args.csv:
        write_csv(args.csv, header, body)
    print(markdown(header, body))


if __name__ == "__main__":
    main()
