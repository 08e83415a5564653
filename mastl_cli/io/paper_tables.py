"""The paper's published numbers (mastl_cli/data/paper_ENV.yaml), keyed like mastl's cells.

A key is (spec, env, n, planner, metric), for runs with a given number of obstacles (0, or the
appendix tables' 8 sampled obstacles); metric is one of mastl's column names
(planning_time_s, finish_rate, safety_rate, success_rate, ttr) and every value is in mastl's
units: seconds, fractions 0..1 for the rates (the file holds the paper's percent), steps for ttr.
Deliberately free of JAX so `mastl eval` can show the paper's numbers without its start-up cost.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources

import yaml

from mastl_cli.errors import MastlError

PaperKey = tuple[str, str, int, str, str]  # (spec, env, n, planner, metric)

# Which table wins where several give the same cell: the rebuttal tables come first, as the
# paper's fullest comparison (all five specs and planners, stated as 30 seeds, the latest
# numbers); the main paper's table and the ablation only fill cells the rebuttal tables lack.
# The appendix tables (one per env, with and without obstacles) come last: their DubinsCar rows
# without obstacles repeat the main table's cells with other numbers.
TABLE_PRECEDENCE = ("tab:rebuttal-perf", "tab:rebuttal-finish-safe",
                    "tab:dubins-spec-v-n-results", "tab:dubins-ode-ablation",
                    "tab:dubins-obs-spec-v-n-results", "tab:single-spec-v-n-results",
                    "tab:double-spec-v-n-results")

PERCENT_METRICS = ("finish_rate", "safety_rate", "success_rate")

_DATA_FILES = ("data/paper_dubins.yaml", "data/paper_si.yaml", "data/paper_di.yaml")


@dataclass(frozen=True)
class PaperValue:
    mean: float
    std: float | None  # None where the table prints no standard deviation
    table: str  # the LaTeX label of the source table, e.g. "tab:rebuttal-perf"


def load_paper_results(table: str | None = None,
                       obstacles: int = 0) -> dict[PaperKey, PaperValue]:
    """Every published cell of runs with `obstacles` obstacles, one value per key by
    TABLE_PRECEDENCE; with `table` (a label in TABLE_PRECEDENCE), only that table's cells.
    The paper has no runs with other obstacle counts than 0 and 8: for those, nothing."""
    by_table = _cells_by_table()
    if table is not None:
        if table not in by_table:
            raise MastlError(f"the paper has no table {table!r}; its tables are "
                             f"{', '.join(TABLE_PRECEDENCE)}")
        return dict(by_table[table].get(obstacles, {}))
    merged: dict[PaperKey, PaperValue] = {}
    for label in TABLE_PRECEDENCE:
        for key, value in by_table[label].get(obstacles, {}).items():
            merged.setdefault(key, value)
    return merged


@functools.cache
def _cells_by_table() -> dict[str, dict[int, dict[PaperKey, PaperValue]]]:
    """table -> obstacles -> key -> value, from every data file."""
    by_table: dict[str, dict[int, dict[PaperKey, PaperValue]]] = {
        label: {} for label in TABLE_PRECEDENCE}
    for data_file in _DATA_FILES:
        text = resources.files("mastl_cli").joinpath(data_file).read_text(encoding="utf-8")
        document = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        env = document["env"]
        for cell in document["cells"]:
            to_unit = _from_percent if cell["metric"] in PERCENT_METRICS else float
            std = cell.get("std")
            key = (cell["spec"], env, int(cell["n"]), cell["planner"], cell["metric"])
            cells = by_table[cell["table"]].setdefault(int(cell.get("obstacles", 0)), {})
            if key in cells:
                raise ValueError(f"{data_file} gives {key} twice in {cell['table']}")
            cells[key] = PaperValue(to_unit(cell["mean"]),
                                    None if std is None else to_unit(std), cell["table"])
    return by_table


def _from_percent(percent: float) -> float:
    # Through the decimal text, so that 97.92 becomes 0.9792 and not 0.9792000000000001.
    return float(f"{float(percent)!r}e-2")
