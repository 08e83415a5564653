"""`mastl eval`'s files: episodes.csv (a row per episode and planner), summary.csv (a row per
cell), and the split of a sweep into shards.

episodes.csv is canonical: rows sorted by (spec, env, n, planner, seed), floats written as
Python's repr (the shortest text that reads back to the same float), ints as ints, an undefined
ttr as an empty cell. So the same rows always give the same bytes, however they were produced:
merging the shards of a sweep gives the file a single run would have written.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import astuple, dataclass, fields
from pathlib import Path
from typing import Iterable, Sequence, TypeVar

import numpy as np

from mastl_cli.errors import MastlError, read_user_file
from mastl_cli.io.atomic import atomic_output

EPISODE_COLUMNS = ("spec", "env", "n", "seed", "planner", "planning_time_s", "finish_rate",
                   "safety_rate", "success_rate", "ttr", "obstacles", "controller",
                   "finished_agents", "plan_satisfied_rate", "plan_length_m", "outside_rate",
                   "refine", "detour")
# Older files hold a prefix of the columns: without finished_agents (every agent stopped when
# it finished), without the plan measures (read as unknown), without refine (plans were
# never refined: 0), or without detour (not recorded: "").
# Runs of a spec file with named specs add these (files without them: one spec for every
# agent, subteam all and team "")
TEAM_COLUMNS = ("subteam", "team")
_ALL_COLUMNS = EPISODE_COLUMNS + TEAM_COLUMNS
_OLDEST_COLUMNS = EPISODE_COLUMNS[:12]
# a file of named specs written before the detour column
_TEAM_COLUMNS_BEFORE_DETOUR = EPISODE_COLUMNS[:-1] + TEAM_COLUMNS
RATE_COLUMNS = ("finish_rate", "safety_rate", "success_rate", "plan_satisfied_rate",
                "outside_rate")
_OPTIONAL_COLUMNS = ("ttr", "plan_satisfied_rate", "plan_length_m", "outside_rate")

EpisodeKey = tuple[str, str, int, str, int]  # (spec, env, n, planner, seed)
RowKey = tuple[str, str, int, str, int, str]  # an episode's key and its row's subteam
CellKey = tuple[str, str, int, str]  # (spec, env, n, planner)
WHOLE_TEAM = "all"  # the subteam of every agent (mastl_cli.dsl.team.WHOLE_TEAM)

T = TypeVar("T")


class EvalFileError(MastlError):
    """An episodes file that cannot be used, or episode files that contradict each other."""


class ShardError(MastlError):
    """A --shard that names no part of the sweep."""


@dataclass(frozen=True)
class EpisodeRow:
    """One episode run by one planner; the rates are over the episode's agents (0..1)."""

    spec: str
    env: str
    n: int
    seed: int
    planner: str
    planning_time_s: float
    finish_rate: float
    safety_rate: float
    success_rate: float
    ttr: float | None  # mean steps to the last waypoint of the successful agents; None if none
    obstacles: int
    controller: str
    finished_agents: str = "stop"  # mastl_cli.sim.FINISHED_AGENTS
    # mastl_cli.planning.measures; None in files written before they were measured
    plan_satisfied_rate: float | None = None
    plan_length_m: float | None = None  # mean over the agents
    outside_rate: float | None = None
    refine: int = 0  # test-time refinement steps of learned plans (mastl_cli.planning.refine)
    # what the agents detoured round (control.detour_words: off, obstacles, obstacles+agents);
    # "" in files written before it was recorded
    detour: str = ""
    # a spec file with named specs has a row per episode for all agents and one per named
    # spec's agents (subteam); team is the composition, like shuttle=4,survey=4 ("" for one
    # spec for every agent)
    subteam: str = WHOLE_TEAM
    team: str = ""

    @property
    def key(self) -> EpisodeKey:
        return (self.spec, self.env, self.n, self.planner, self.seed)

    @property
    def row_key(self) -> RowKey:
        return (*self.key, self.subteam)

    @property
    def cell(self) -> CellKey:
        return (self.spec, self.env, self.n, self.planner)

    @property
    def settings(self) -> str:
        return run_settings(self.obstacles, self.controller, self.finished_agents, self.refine,
                            self.team, self.detour)


_INT_COLUMNS = ("n", "seed", "obstacles", "refine")
_TEXT_COLUMNS = ("spec", "env", "planner", "controller", "finished_agents", "subteam")
_MAY_BE_EMPTY = ("team", "detour")


def write_episodes(path: str | Path, rows: Iterable[EpisodeRow]) -> None:
    """Write the rows in canonical order, atomically. Identical duplicates are written once;
    two different rows for one episode are an EvalFileError."""
    rows = _canonical((row, "the rows to write") for row in rows)
    teams = any(row.subteam != WHOLE_TEAM or row.team for row in rows)
    columns = _ALL_COLUMNS if teams else EPISODE_COLUMNS
    _write_csv(path, columns, [astuple(row)[:len(columns)] for row in rows])


def read_episodes(path: str | Path) -> list[EpisodeRow]:
    """The rows of an episodes file, in file order."""
    path = Path(path)
    text = read_user_file(path, "episodes file")
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)  # as csv.writer writes
    try:
        header = next(reader, None)
        if header is None:
            raise EvalFileError(f"episodes file {path} is empty; its first line must be the "
                                f"header {','.join(EPISODE_COLUMNS)}")
        header = tuple(header)
        known = (len(_OLDEST_COLUMNS) <= len(header) <= len(EPISODE_COLUMNS)
                 and header == EPISODE_COLUMNS[:len(header)]) or header in (
            _ALL_COLUMNS, _TEAM_COLUMNS_BEFORE_DETOUR)
        if not known:
            raise EvalFileError(f"{path}:1: the header is {','.join(header)}, not the episodes "
                                f"header {','.join(EPISODE_COLUMNS)}")
        return [_parse_episode(path, reader.line_num, cells, header)
                for cells in reader if cells]
    except csv.Error as error:
        raise EvalFileError(f"{path}:{reader.line_num}: not CSV: {error}") from None


def merge_episode_files(paths: Iterable[str | Path]) -> list[EpisodeRow]:
    """The union of the files' rows in canonical order; an episode found twice with different
    values is an EvalFileError naming it and the two files."""
    return _canonical((row, str(path)) for path in paths for row in read_episodes(path))


def done_keys(rows: Iterable[EpisodeRow]) -> set[EpisodeKey]:
    """The (spec, env, n, planner, seed) of every row: the episodes --resume skips (an
    episode's sub-team rows are written with its all row, at once)."""
    return {row.key for row in rows}


def _canonical(sourced_rows: Iterable[tuple[EpisodeRow, str]]) -> list[EpisodeRow]:
    kept: dict[RowKey, tuple[EpisodeRow, str]] = {}
    for row, source in sourced_rows:
        first, first_source = kept.setdefault(row.row_key, (row, source))
        if first != row:
            where = (f"twice in {source}" if source == first_source
                     else f"in {first_source} and in {source}")
            subteam = "" if row.subteam == WHOLE_TEAM else f" subteam={row.subteam}"
            raise EvalFileError(f"episode spec={row.spec} env={row.env} n={row.n} "
                                f"planner={row.planner} seed={row.seed}{subteam} is {where} "
                                "with different values")
    # each episode's all row first, then its sub-teams
    order = sorted(kept, key=lambda key: (*key[:5], key[5] != WHOLE_TEAM, key[5]))
    return [kept[key][0] for key in order]


def _parse_episode(path: Path, line: int, cells: list[str],
                   columns: tuple[str, ...]) -> EpisodeRow:
    if len(cells) != len(columns):
        raise EvalFileError(f"{path}:{line}: the row has {len(cells)} cells, but the header "
                            f"names {len(columns)} columns")
    values = {}
    for name, cell in zip(columns, cells):
        if name in _MAY_BE_EMPTY:
            values[name] = cell
        elif name in _TEXT_COLUMNS:
            if not cell:
                raise EvalFileError(f"{path}:{line}: column {name} is empty")
            values[name] = cell
        elif name in _OPTIONAL_COLUMNS and cell == "":
            values[name] = None
        elif name in _INT_COLUMNS:
            values[name] = _parse_number(path, line, name, cell, int, "a whole number")
        else:
            values[name] = _parse_number(path, line, name, cell, float, "a number")
            if not math.isfinite(values[name]) or values[name] < 0:
                raise EvalFileError(f"{path}:{line}: column {name} is {cell}, but it must be "
                                    "finite and not negative")
            if name in RATE_COLUMNS and values[name] > 1:
                raise EvalFileError(f"{path}:{line}: column {name} is {cell}, but a rate is a "
                                    "fraction from 0 to 1")
    return EpisodeRow(**values)


def _parse_number(path: Path, line: int, name: str, cell: str, kind: type, what: str):
    try:
        return kind(cell)
    except ValueError:
        raise EvalFileError(f"{path}:{line}: column {name} holds {cell!r}, not {what}") from None


# ---------------------------------------------------------------------------------- summary

_STAT_METRICS = ("planning_time_s", "finish_rate", "safety_rate", "success_rate", "ttr",
                 "plan_satisfied_rate", "plan_length_m", "outside_rate")


@dataclass(frozen=True)
class CellSummary:
    """The episodes of one (spec, env, n, planner). A std is the sample standard deviation
    (ddof=1), None where fewer than two values exist; ttr statistics are over the episodes with
    a ttr (ttr_episodes of them), None where there are none."""

    spec: str
    env: str
    n: int
    planner: str
    episodes: int
    planning_time_s_mean: float
    planning_time_s_median: float
    planning_time_s_std: float | None
    finish_rate_mean: float
    finish_rate_std: float | None
    safety_rate_mean: float
    safety_rate_std: float | None
    success_rate_mean: float
    success_rate_std: float | None
    ttr_episodes: int
    ttr_mean: float | None
    ttr_std: float | None
    # None where the episodes predate the plan measures
    plan_satisfied_rate_mean: float | None = None
    plan_satisfied_rate_std: float | None = None
    plan_length_m_mean: float | None = None
    plan_length_m_std: float | None = None
    outside_rate_mean: float | None = None
    outside_rate_std: float | None = None
    # every episode of a cell ran with the same settings (run_settings), obstacles among them
    obstacles: int = 0
    subteam: str = WHOLE_TEAM  # the agents summarised: all, or one named spec's
    team: str = ""  # the composition, for a spec file with named specs
    detour: str = ""  # EpisodeRow.detour

    @property
    def cell(self) -> CellKey:
        return (self.spec, self.env, self.n, self.planner)

    def mean(self, metric: str) -> float | None:
        return getattr(self, f"{metric}_mean")

    def std(self, metric: str) -> float | None:
        return getattr(self, f"{metric}_std")


SUMMARY_COLUMNS = tuple(field.name for field in fields(CellSummary))


def run_settings(obstacles: int, controller: str, finished_agents: str, refine: int = 0,
                 team: str = "", detour: str = "") -> str:
    """What, besides the cell, decides an episode's numbers: the episodes of one cell must
    agree on it for their mean to mean anything. detour: control.detour_words ("" where it
    was not recorded)."""
    return (f"obstacles={obstacles} controller={controller} finished_agents={finished_agents}"
            + (f" refine={refine}" if refine else "") + (f" team={team}" if team else "")
            + (f" detour={detour}" if detour else ""))


def summarize_cells(rows: Iterable[EpisodeRow]) -> list[CellSummary]:
    """One summary per (spec, env, n, planner) and subteam, sorted by the cell, all first. A
    cell whose episodes were run with different settings (run_settings) is an
    EvalFileError."""
    rows = list(rows)
    cells: dict[CellKey, list[EpisodeRow]] = {}
    for row in rows:
        cells.setdefault(row.cell, []).append(row)
    for (spec, env, n, planner), cell_rows in cells.items():
        settings = sorted({row.settings for row in cell_rows})
        if len(settings) > 1:
            raise EvalFileError(f"the episodes of spec={spec} env={env} n={n} "
                                f"planner={planner} were run with different settings "
                                f"({'; '.join(settings)}); keep each setting in its own "
                                "folder")
    summaries = []
    for cell in sorted(cells):
        by_subteam: dict[str, list[EpisodeRow]] = {}
        for row in cells[cell]:
            by_subteam.setdefault(row.subteam, []).append(row)
        summaries += [_summarize(cell, by_subteam[subteam]) for subteam in
                      sorted(by_subteam, key=lambda name: (name != WHOLE_TEAM, name))]
    return summaries


def write_summary(path: str | Path, summaries: Iterable[CellSummary]) -> None:
    """summary.csv: SUMMARY_COLUMNS, a row per cell in the given order, atomically."""
    _write_csv(path, SUMMARY_COLUMNS, [astuple(summary) for summary in summaries])


def _summarize(cell: CellKey, rows: list[EpisodeRow]) -> CellSummary:
    stats: dict[str, float | int | None] = {}
    for metric in _STAT_METRICS:
        values = np.array([getattr(row, metric) for row in rows
                           if getattr(row, metric) is not None], dtype=np.float64)
        stats[f"{metric}_mean"] = float(values.mean()) if len(values) else None
        stats[f"{metric}_std"] = float(values.std(ddof=1)) if len(values) > 1 else None
    times = [row.planning_time_s for row in rows]
    return CellSummary(*cell, episodes=len(rows), planning_time_s_median=float(np.median(times)),
                       ttr_episodes=sum(row.ttr is not None for row in rows),
                       obstacles=rows[0].obstacles, subteam=rows[0].subteam,
                       team=rows[0].team, detour=rows[0].detour, **stats)


def _write_csv(path: str | Path, header: Sequence[str], rows: Iterable[tuple]) -> None:
    with atomic_output(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(header)
        writer.writerows([_cell_text(value) for value in row] for row in rows)


def _cell_text(value) -> str:
    if value is None:
        return ""
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


# ----------------------------------------------------------------------------------- shards

_SHARD_PATTERN = re.compile(r"\s*(\d+)\s*/\s*(\d+)\s*")


def parse_shard(text: str) -> tuple[int, int]:
    """'I/K' -> (I, K): the I-th of K parts, I counted from 1 (so `--shard
    $SLURM_ARRAY_TASK_ID/K` fits an array submitted with --array=1-K)."""
    match = _SHARD_PATTERN.fullmatch(text)
    if match is None:
        raise ShardError(f"shard {text!r} is not of the form I/K, like 1/4 for the first of "
                         "four parts")
    shard, shards = int(match.group(1)), int(match.group(2))
    check_shard(shard, shards)
    return shard, shards


def check_shard(shard: int, shards: int) -> None:
    if shards < 1:
        raise ShardError(f"shard {shard}/{shards} names {shards} parts, but there must be at "
                         "least one")
    if not 1 <= shard <= shards:
        raise ShardError(f"shard {shard}/{shards} does not exist: of {shards} parts, I runs "
                         f"from 1 to {shards}")


def shard_of(index: int, shards: int) -> int:
    """The part (1..shards) that holds item `index` of the job list: round-robin, so every
    part gets an even mix of the list's cells. Every shard must build the list in one order."""
    return index % shards + 1


def select_shard(items: Sequence[T], shard: int, shards: int) -> list[T]:
    """The items of part `shard` of `shards` (1-based); the parts are disjoint and cover items."""
    check_shard(shard, shards)
    return [item for index, item in enumerate(items) if shard_of(index, shards) == shard]
