"""Bar charts of a sweep, as the paper's appendix figures: per env and metric one PNG, a group
of bars per (spec, N), a bar per planner with its standard deviation as an error bar, and
optionally the paper's published value as a hatched bar beside each of ours.

Built on matplotlib.figure.Figure (no pyplot, so no window or global backend state); PNGs are
drawn by the Agg renderer and written atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Mapping

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from mastl_cli.io.atomic import atomic_output
from mastl_cli.io.eval_csv import CellSummary
from mastl_cli.io.paper_tables import PaperKey, PaperValue

PLOT_METRICS = ("success_rate", "finish_rate", "safety_rate", "planning_time_s", "ttr")
PLANNER_ORDER = ("gnn-ode", "ode", "milp", "milp-shared")  # others follow, alphabetically

_AXIS_LABELS = {"success_rate": "success rate", "finish_rate": "finish rate",
                "safety_rate": "safety rate", "planning_time_s": "planning time (s, log scale)",
                "ttr": "time to reach (steps)"}
_LOG_METRICS = ("planning_time_s",)  # spans 0.01 s (learned) to minutes (MILP)
_GROUP_WIDTH = 0.8  # of the 1.0 between group centres


def plot_summary(summaries: Iterable[CellSummary], out_dir: str | Path,
                 paper: Mapping[PaperKey, PaperValue] | None = None) -> list[Path]:
    """Write OUT_DIR/ENV_METRIC.png for every env in the summaries and metric in PLOT_METRICS;
    `paper` is load_paper_results()'s dict. Returns the files written."""
    by_env: dict[str, list[CellSummary]] = {}
    for summary in summaries:
        by_env.setdefault(summary.env, []).append(summary)
    written = []
    for env in sorted(by_env):
        for metric in PLOT_METRICS:
            path = Path(out_dir) / f"{env}_{metric}.png"
            figure = _bar_chart(env, by_env[env], metric, paper)
            with atomic_output(path, "wb") as handle:
                figure.savefig(handle, format="png")
            written.append(path)
    return written


def _bar_chart(env: str, summaries: list[CellSummary], metric: str,
               paper: Mapping[PaperKey, PaperValue] | None) -> Figure:
    cells = {(s.spec, s.n, s.planner): s for s in summaries}
    groups = sorted({(s.spec, s.n) for s in summaries})
    planners = sorted({s.planner for s in summaries}, key=_planner_rank)
    bars_per_planner = 1 if paper is None else 2
    bar_width = _GROUP_WIDTH / (len(planners) * bars_per_planner)
    centres = np.arange(len(groups), dtype=np.float64)
    colors = matplotlib.colormaps["tab10"].colors

    figure = Figure(figsize=(max(6.0, 0.9 * len(groups) + 2.0), 4.5), layout="constrained")
    axes = figure.add_subplot()
    for index, planner in enumerate(planners):
        color = colors[index % len(colors)]
        left = centres - _GROUP_WIDTH / 2 + (index * bars_per_planner + 0.5) * bar_width
        ours = [cells.get((spec, n, planner)) for spec, n in groups]
        axes.bar(left, [_or_nan(cell and cell.mean(metric)) for cell in ours], bar_width,
                 yerr=[_or_nan(cell and cell.std(metric), 0.0) for cell in ours],
                 color=color, capsize=2, error_kw={"linewidth": 0.8}, label=planner)
        if paper is not None:
            published = [paper.get((spec, env, n, planner, metric)) for spec, n in groups]
            axes.bar(left + bar_width, [_or_nan(value and value.mean) for value in published],
                     bar_width, facecolor="white", edgecolor=color, hatch="///",
                     label=f"{planner} (paper)")
    axes.set_xticks(centres, [f"{spec}\nN={n}" for spec, n in groups])
    axes.set_xlim(-0.5, len(groups) - 0.5)  # missing bars (NaN) must not shift the groups
    axes.set_ylabel(_AXIS_LABELS[metric])
    if metric in _LOG_METRICS:
        axes.set_yscale("log", nonpositive="clip")
    else:
        axes.set_ylim(bottom=0.0)
    axes.set_title(f"{env}: {metric} (bar: mean, whisker: std)", loc="left", fontsize=10)
    axes.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return figure


def _planner_rank(planner: str) -> tuple[int, str]:
    return (PLANNER_ORDER.index(planner) if planner in PLANNER_ORDER else len(PLANNER_ORDER),
            planner)


def _or_nan(value: float | None, missing: float = float("nan")) -> float:
    """A bar's height or error, with `missing` where there is no value (NaN: no bar)."""
    return missing if value is None else value
