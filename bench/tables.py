"""Markdown tables from the CSVs under bench/eval/, for RESULTS.md and the bench scripts.

Every table in bench/RESULTS.md sits between two markers that name what it is made from:

    <!-- table: csv bench/eval/robustness.csv -->
    <!-- table: pivot bench/eval/controller.csv env,n seeds controller safety_rate,... -->
    <!-- table: eval success_rate,finish_rate bench/eval/dubins-learned-summary.csv ... -->
    <!-- table: compare success_rate gnn-ode LABEL=bench/eval/X-summary.csv ... -->
    ...the table...
    <!-- /table -->

`python bench/eval_table.py --results bench/RESULTS.md` rewrites every such table from its
CSVs; `--check` only says which are out of date. So the document's numbers are the CSVs'.
"""

from __future__ import annotations

import csv
import functools
import re
import shlex
from pathlib import Path

from mastl_cli.io.atomic import atomic_output
from mastl_cli.io.paper_tables import load_paper_results

ROOT = Path(__file__).resolve().parent.parent
# The paper's bar for a cell: the better of its two DubinsCar tables.
BAR_TABLES = ("tab:rebuttal-perf", "tab:dubins-spec-v-n-results")
BLOCK = re.compile(r"(<!-- table: (?P<source>[^\n]*?) -->\n)(?P<body>.*?)(<!-- /table -->)",
                   re.DOTALL)


def markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def write_csv(path: str | Path, header: list[str], rows: list[list]) -> None:
    """The table as CSV, written atomically (bench scripts' --csv)."""
    with atomic_output(path, newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)


def read_rows(path: str | Path) -> list[dict[str, str]]:
    with open(ROOT / path, newline="") as handle:
        return list(csv.DictReader(handle))


def csv_table(path: str) -> str:
    """The CSV as it is: its header and its cells, verbatim."""
    with open(ROOT / path, newline="") as handle:
        header, *rows = list(csv.reader(handle))
    return markdown(header, rows)


def pivot_table(path: str, row_keys: str, column_key: str, values: str) -> str:
    """A long CSV made wide: a row per distinct value of the row_keys columns, a column per
    value of column_key, each cell the values columns joined by ' / ' ('-' where absent)."""
    keys, fields = row_keys.split(","), values.split(",")
    rows = read_rows(path)
    columns = list(dict.fromkeys(row[column_key] for row in rows))
    cells = {(tuple(row[k] for k in keys), row[column_key]): " / ".join(row[f] for f in fields)
             for row in rows}
    body = [[*key, *(cells.get((key, column), "-") for column in columns)]
            for key in dict.fromkeys(tuple(row[k] for k in keys) for row in rows)]
    # a numeric column value names its key too: "N = 8", not "8"
    header = [f"{column_key} = {c}" if c.replace(".", "").isdigit() else c for c in columns]
    return markdown([*keys, *header], body)


def show(metric: str, value: float | None) -> str:
    if value is None:
        return "-"
    if metric.endswith("_rate"):
        return f"{100 * value:.1f}"
    if metric == "planning_time_s":
        return f"{1e3 * value:.2f}"
    return f"{value:.0f}"


SHORT_NAMES = {"success_rate": "success", "finish_rate": "finish", "safety_rate": "safety",
               "ttr": "ttr", "planning_time_s": "planning (ms)",
               "plan_satisfied_rate": "plans ok"}


@functools.cache
def _paper_results(obstacles: int) -> dict:
    return load_paper_results(obstacles=obstacles)


def eval_table(metrics: str, *paths: str, horizons: dict[str, int] | None = None) -> str:
    """Metrics (comma-separated) of `mastl eval` summary CSVs, a row per (spec, N), a column
    per planner and metric: ours / the paper's run of the same env and obstacle count
    (tab:rebuttal-perf and its siblings; summaries older than their obstacles column ran
    without obstacles). A ttr of the paper's beyond our horizon 5 k T is marked n/c: not
    comparable."""
    metric_list = metrics.split(",")
    rows = [row for path in paths for row in read_rows(path)]
    planners = list(dict.fromkeys(r["planner"] for r in rows))
    cells = {(r["spec"], int(r["n"]), r["planner"]): r for r in rows}
    keys = sorted(dict.fromkeys((r["spec"], int(r["n"])) for r in rows))
    horizons = horizons or _horizons()
    body = []
    for spec, n in keys:
        texts = []
        for planner, metric in [(p, m) for p in planners for m in metric_list]:
            row = cells.get((spec, n, planner))
            value = row.get(f"{metric}_mean") if row else None
            ours = show(metric, float(value)) if value not in (None, "") else "-"
            published = None
            if row is not None:
                paper = _paper_results(int(row.get("obstacles") or 0))
                published = paper.get((spec, row["env"], n, planner, metric))
            if published is not None:
                theirs = show(metric, published.mean)
                if metric == "ttr" and published.mean > horizons.get(spec, float("inf")):
                    theirs += " n/c"
                ours += f" / {theirs}"
            texts.append(ours)
        body.append([spec, str(n), *texts])
    columns = (planners if len(metric_list) == 1 else
               [f"{p} {SHORT_NAMES.get(m, m)}" for p in planners for m in metric_list])
    return markdown(["spec", "N", *columns], body)


def compare_table(metric: str, planner: str, *runs: str) -> str:
    """One planner's metric in several runs (LABEL=PATH of summary CSVs) beside the paper's
    bar, with each run's mean over the cells as the last row."""
    by_run = {}
    for run in runs:
        label, _, path = run.partition("=")
        by_run[label] = {(row["spec"], int(row["n"])): float(row[f"{metric}_mean"])
                         for row in read_rows(path) if row["planner"] == planner}
    papers = [load_paper_results(table) for table in BAR_TABLES]
    cells = sorted(set().union(*by_run.values()))
    body = []
    for spec, n in cells:
        key = (spec, "dubins", n, planner, metric)
        published = [paper[key].mean for paper in papers if key in paper]
        values = [show(metric, run.get((spec, n))) for run in by_run.values()]
        body.append([spec, str(n), *values, show(metric, max(published) if published else None)])
    means = [show(metric, sum(run.values()) / len(run)) if len(run) == len(cells) else "-"
             for run in by_run.values()]
    body.append(["mean", "", *means, ""])
    return markdown(["spec", "N", *by_run, "paper's bar"], body)


def render(source: str) -> str:
    kind, *args = shlex.split(source)
    if kind == "csv":
        return csv_table(*args)
    if kind == "pivot":
        return pivot_table(*args)
    if kind == "eval":
        return eval_table(*args)
    if kind == "compare":
        return compare_table(*args)
    raise ValueError(f"unknown table kind {kind!r} in <!-- table: {source} -->")


def regenerate(text: str) -> tuple[str, list[str]]:
    """The document with every marked table rebuilt, and the sources of those that changed."""
    changed = []

    def rebuild(match: re.Match) -> str:
        table = render(match["source"])
        if table != match["body"]:
            changed.append(match["source"])
        return match.group(1) + table + match.group(4)

    return BLOCK.sub(rebuild, text), changed


@functools.cache
def _horizons() -> dict[str, int]:
    """The evaluation horizon 5 k T of each shipped spec, by its file's stem."""
    from mastl_cli.dsl import load_spec

    return {path.stem: 5 * spec.plan.interval * spec.plan.length
            for path in sorted((ROOT / "specs").glob("*.stl"))
            for spec in [load_spec(path)]}
