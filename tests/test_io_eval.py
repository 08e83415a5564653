"""`mastl eval`'s library pieces: the paper's numbers, episodes / summary CSVs, shards, charts."""

from __future__ import annotations

import csv
import fnmatch
import itertools
import random
import re
import subprocess
import sys
import tomllib
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest

from mastl_cli.errors import MastlError
from mastl_cli.io.eval_csv import (
    EPISODE_COLUMNS,
    SUMMARY_COLUMNS,
    TEAM_COLUMNS,
    CellSummary,
    EpisodeRow,
    EvalFileError,
    ShardError,
    done_keys,
    merge_episode_files,
    parse_shard,
    read_episodes,
    select_shard,
    shard_of,
    summarize_cells,
    write_episodes,
    write_summary,
)
from mastl_cli.io.eval_plots import PLOT_METRICS, plot_summary
from mastl_cli.io.paper_tables import (
    TABLE_PRECEDENCE,
    PaperValue,
    load_paper_results,
)

REPO = Path(__file__).resolve().parents[1]
PAPER_TEX = REPO.parent / "shared" / "paper" / "mastl-paper.tex"

SPECS = ("branch", "cover", "loop", "seq", "signal")
REBUTTAL_PLANNERS = ("ce", "gnn-ode", "ode", "milp", "milp-shared")
RATES = ("finish_rate", "safety_rate", "success_rate")

# The column layout of each table, read off its LaTeX header: (metric, planner) per data
# column after Spec and N; planner None for columns mastl does not use.
TABLE_COLUMNS = {
    "tab:rebuttal-perf": [(metric, planner)
                          for metric in ("planning_time_s", "success_rate", "ttr")
                          for planner in REBUTTAL_PLANNERS],
    "tab:rebuttal-finish-safe": [(metric, planner) for metric in ("finish_rate", "safety_rate")
                                 for planner in REBUTTAL_PLANNERS],
    "tab:dubins-spec-v-n-results": [(metric, planner)
                                    for metric in ("planning_time_s", *RATES, "ttr")
                                    for planner in ("gnn-ode", "milp")],
    "tab:dubins-ode-ablation": [(metric, planner) for metric in (*RATES, "ttr")
                                for planner in (None, "ode")],  # None: "percentage change"
}
# The appendix tables: rows Spec & Obs & N, then finish, safety, success and TtR of GNN-ODE,
# ODE and STLPY; Obs 'N' is no obstacles, 'Y' the 8 sampled obstacles.
APPENDIX_TABLES = {"tab:single-spec-v-n-results": "si", "tab:double-spec-v-n-results": "di",
                   "tab:dubins-obs-spec-v-n-results": "dubins"}
APPENDIX_COLUMNS = [(metric, planner) for metric in (*RATES, "ttr")
                    for planner in ("gnn-ode", "ode", "milp")]
APPENDIX_ROWS = {  # verbatim
    ("tab:single-spec-v-n-results", "cover", 8, 16):
        r"&  & 16 & 96.00 & 98.00 & 91.00 & 100.00 & 100.00 & 97.50 & 96.25 & 97.50 & 91.25 "
        r"& 1040.65 & 1043.66 & 386.12 \\",
    ("tab:dubins-obs-spec-v-n-results", "loop", 8, 32):
        r"&  & 32 & 89.00 & 91.00 & 88.00 & 80.62 & 13.75 & 31.25 & 76.25 & 8.12 & 24.38 "
        r"& 2138.35 & 4274.29 & 1672.91 \\",
    ("tab:double-spec-v-n-results", "branch", 0, 8):
        r"\multirow[t]{6}{*}[-1em]{\STAB{\rotatebox[origin=c]{90}{\footnotesize Branch}}} "
        r"& \multirow[t]{3}{*}{N} & 8 & 100.00 & 100.00 & 100.00 & 100.00 & 100.00 & 100.00 "
        r"& 100.00 & 100.00 & 100.00 & 1384.75 & 536.00 & 379.50 \\",
}

# Rows copied verbatim from mastl-paper.tex, so these checks run without the paper at hand.
LATEX_ROWS = {
    ("tab:rebuttal-perf", "seq", 8):
        r" & 8 & 16.35 & 0.02 & \textbf{0.01} & 3.46 & 0.66 & 95.00 & 97.92 & 77.50 & 97.50 "
        r"& \textbf{100.00} & 1044.00 & 1069.44 & 1296.13 & \textbf{637.11} & 850.75 \\",
    ("tab:rebuttal-perf", "signal", 8):
        r"\multirow[t]{6}{*}[-1em]{\STAB{\rotatebox[origin=c]{90}{\footnotesize Signal}}} & 8 "
        r"& 56.59 & 0.02 & \textbf{0.01} & 13.60 & 17.87 & 0.00 & \textbf{100.00} "
        r"& \textbf{100.00} & 97.92 & \textbf{100.00} & - & 2338.50 & 4179.25 "
        r"& \textbf{976.53} & 1137.25 \\",
    ("tab:rebuttal-finish-safe", "loop", 32):
        r" & 32 & 11.00 & 99.00 & \textbf{100.00} & \textbf{100.00} & 99.00 & 28.12 "
        r"& \textbf{98.85} & 72.50 & 38.75 & 27.29 \\",
    ("tab:dubins-spec-v-n-results", "branch", 8):
        r"\multirow[t]{3}{*}[-1.2em]{\STAB{\rotatebox[origin=c]{90}{\footnotesize Branch}}} "
        r"& 8 & \textbf{0.05} & 22.48 & \textbf{100.00} & 100.00 & \textbf{100.00} & 85.00 "
        r"& \textbf{100.00} & 85.00 & 712.50 & \textbf{357.00 } \\",
    ("tab:dubins-ode-ablation", "seq", 16):
        r" & 16 & -32.22 & 61.00 & -1.33 & 92.50 & -28.99 & 61.25 &  15.30 & 1352.94 \\",
}


def latex_cells(row: str) -> tuple[int, list[str]]:
    """(N, the data cells after Spec and N) of a LaTeX table row, with \\textbf dropped."""
    cells = [cell.strip() for cell in row.split("\\\\")[0].split("&")]
    values = [re.sub(r"\\textbf\{\s*(.*?)\s*\}", r"\1", cell) for cell in cells[2:]]
    return int(cells[1]), values


def in_mastl_units(metric: str, printed: str) -> float:
    return float(printed) / 100 if metric in RATES else float(printed)


def expected_cells(table: str, spec: str, row: str) -> dict:
    n, printed = latex_cells(row)
    columns = TABLE_COLUMNS[table]
    assert len(printed) == len(columns)
    return {(spec, "dubins", n, planner, metric): in_mastl_units(metric, text)
            for (metric, planner), text in zip(columns, printed)
            if planner is not None and text != "-"}


# ------------------------------------------------------------------------------ paper data

@pytest.mark.parametrize("table, spec, n", list(LATEX_ROWS))
def test_paper_cells_equal_the_latex_rows(table, spec, n):
    expected = expected_cells(table, spec, LATEX_ROWS[table, spec, n])
    cells = load_paper_results(table=table)
    assert {key: cells[key].mean for key in expected} == pytest.approx(expected, rel=1e-12)
    assert all(cells[key].table == table and cells[key].std is None for key in expected)


def test_named_cells_in_mastl_units():
    paper = load_paper_results()
    assert paper["seq", "dubins", 8, "gnn-ode", "success_rate"] == PaperValue(
        0.9792, None, "tab:rebuttal-perf")
    assert paper["seq", "dubins", 32, "milp", "planning_time_s"].mean == 13.62
    assert paper["loop", "dubins", 32, "gnn-ode", "safety_rate"].table == \
        "tab:rebuttal-finish-safe"


def appendix_cells(row: str) -> tuple[str | None, int, dict]:
    """(Obs flag or None where the row leaves it to the one above, N, {(metric, planner):
    value in mastl's units}) of an appendix table row."""
    cells = [cell.strip() for cell in row.split("\\\\")[0].split("&")]
    flag = re.search(r"\{([NY])\}$", cells[1])
    values = [re.sub(r"\\textbf\{\s*(.*?)\s*\}", r"\1", cell) for cell in cells[3:]]
    assert len(values) == len(APPENDIX_COLUMNS)
    return (flag.group(1) if flag else None, int(cells[2]),
            {column: in_mastl_units(column[0], text)
             for column, text in zip(APPENDIX_COLUMNS, values) if text != "-"})


@pytest.mark.parametrize("table, spec, obstacles, n", list(APPENDIX_ROWS))
def test_appendix_cells_equal_the_latex_rows(table, spec, obstacles, n):
    flag, printed_n, values = appendix_cells(APPENDIX_ROWS[table, spec, obstacles, n])
    assert printed_n == n and flag in (None, {0: "N", 8: "Y"}[obstacles])
    cells = load_paper_results(table=table, obstacles=obstacles)
    env = APPENDIX_TABLES[table]
    assert {column: cells[spec, env, n, column[1], column[0]].mean for column in values} == \
        pytest.approx(values, rel=1e-12)


@pytest.mark.skipif(not PAPER_TEX.exists(), reason=f"the paper's source {PAPER_TEX} is absent")
def test_every_appendix_cell_equals_the_tex_file():
    tex = PAPER_TEX.read_text(encoding="utf-8")
    spec_names = {"Branch": "branch", "Cover": "cover", "Loop": "loop", "Sequence": "seq"}
    for table, env in APPENDIX_TABLES.items():
        label_at = tex.index(f"\\label{{{table}}}")
        begin = tex.rindex("\\begin{tabular}", 0, label_at)
        body = tex[begin:tex.index("\\end{tabular}", begin)]
        expected, spec, obstacles = {0: {}, 8: {}}, None, None
        for line in body.splitlines():
            named = re.search(r"\\footnotesize ([A-Za-z.]+)", line)
            spec = spec_names[named.group(1)] if named else spec
            if re.match(r"[^&]*&[^&]*&\s*\d+\s*&", line):
                flag, n, values = appendix_cells(line)
                obstacles = {"N": 0, "Y": 8}[flag] if flag else obstacles
                expected[obstacles].update({(spec, env, n, planner, metric): value
                                            for (metric, planner), value in values.items()})
        for count, cells in expected.items():
            assert len(cells) == 4 * 3 * 12, (table, count)  # specs x N x columns
            loaded = load_paper_results(table=table, obstacles=count)
            assert {key: value.mean for key, value in loaded.items()} == \
                pytest.approx(cells, rel=1e-12), (table, count)


def test_obstacle_runs_compare_with_the_appendix_and_others_with_nothing():
    with_obstacles = load_paper_results(obstacles=8)
    assert with_obstacles["cover", "si", 16, "gnn-ode", "success_rate"] == PaperValue(
        0.9625, None, "tab:single-spec-v-n-results")
    assert ("seq", "dubins", 8, "ce", "success_rate") not in with_obstacles
    # without obstacles the rebuttal and main tables win over the appendix's DubinsCar rows
    key = ("branch", "dubins", 8, "gnn-ode", "ttr")
    assert load_paper_results()[key].table == "tab:rebuttal-perf"
    assert load_paper_results(table="tab:dubins-obs-spec-v-n-results")[key].mean == 1768.75
    assert load_paper_results()["loop", "di", 32, "ode", "success_rate"].mean == 0.9312
    assert load_paper_results(obstacles=4) == {}


@pytest.mark.skipif(not PAPER_TEX.exists(), reason=f"the paper's source {PAPER_TEX} is absent")
def test_every_paper_cell_equals_the_tex_file():
    tex = PAPER_TEX.read_text(encoding="utf-8")
    spec_names = {"Branch": "branch", "Cover": "cover", "Loop": "loop", "Seq.": "seq",
                  "Sequence": "seq", "Signal": "signal"}
    for table in TABLE_COLUMNS:
        label_at = tex.index(f"\\label{{{table}}}")
        begin = tex.rindex("\\begin{tabular}", 0, label_at)
        body = tex[begin:tex.index("\\end{tabular}", begin)]
        expected, spec = {}, None
        for line in body.splitlines():
            named = re.search(r"\\footnotesize ([A-Za-z.]+)", line)
            spec = spec_names[named.group(1)] if named else spec
            if re.match(r"[^&]*&\s*\d+\s*&", line):
                expected.update(expected_cells(table, spec, line))
        cells = load_paper_results(table=table)
        assert {key: value.mean for key, value in cells.items()} == \
            pytest.approx(expected, rel=1e-12), table


def test_every_rebuttal_cell_is_present_and_wins():
    paper = load_paper_results()
    for spec, n, planner in itertools.product(SPECS, (8, 16, 32), REBUTTAL_PLANNERS):
        for metric, table in [("planning_time_s", "tab:rebuttal-perf"),
                              ("success_rate", "tab:rebuttal-perf"),
                              ("ttr", "tab:rebuttal-perf"),
                              ("finish_rate", "tab:rebuttal-finish-safe"),
                              ("safety_rate", "tab:rebuttal-finish-safe")]:
            key = (spec, "dubins", n, planner, metric)
            if key[3:] == ("ce", "ttr") and spec == "signal" and n < 32:
                assert key not in paper  # printed as '-': no CE run succeeded
            else:
                assert paper[key].table == table, key


def test_other_tables_stay_readable_by_label():
    key = ("seq", "dubins", 8, "gnn-ode", "planning_time_s")
    assert load_paper_results()[key].mean == 0.02
    assert load_paper_results(table="tab:dubins-spec-v-n-results")[key].mean == 0.07
    ablation = load_paper_results(table="tab:dubins-ode-ablation")
    assert ablation["cover", "dubins", 32, "ode", "success_rate"].mean == 0.9062
    assert {key[3] for key in ablation} == {"ode"}
    assert set(TABLE_PRECEDENCE) == set(TABLE_COLUMNS) | set(APPENDIX_TABLES)
    with pytest.raises(MastlError, match="no table 'tab:nope'"):
        load_paper_results(table="tab:nope")


def test_paper_and_csv_modules_import_without_jax():
    code = ("import sys, mastl_cli.io.paper_tables, mastl_cli.io.eval_csv; "
            "sys.exit('jax' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO).returncode == 0


def test_data_file_is_package_data():
    config = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    patterns = config["tool"]["setuptools"]["package-data"]["mastl_cli"]
    for name in ("dubins", "si", "di"):
        assert any(fnmatch.fnmatch(f"data/paper_{name}.yaml", pattern) for pattern in patterns)


# ---------------------------------------------------------------------------------- episodes

def episode(spec="seq", n=8, seed=0, planner="gnn-ode", **values) -> EpisodeRow:
    defaults = dict(env="dubins", planning_time_s=0.1 + 0.2, finish_rate=0.875,
                    safety_rate=1.0, success_rate=0.875, ttr=1069.4375, obstacles=0,
                    controller="gcbf+")
    return EpisodeRow(spec=spec, n=n, seed=seed, planner=planner, **{**defaults, **values})


def sweep() -> list[EpisodeRow]:
    rng = np.random.default_rng(7)
    rows = []
    for spec, n, planner, seed in itertools.product(("seq", "loop"), (8, 16),
                                                    ("gnn-ode", "milp"), range(3)):
        success = float(rng.integers(0, n + 1) / n)
        rows.append(episode(spec, n, seed, planner, planning_time_s=rng.exponential(2.0),
                            success_rate=success, finish_rate=success,
                            ttr=None if success == 0 else rng.uniform(500, 1500)))
    return rows


def test_episode_columns():
    assert EPISODE_COLUMNS[:10] == ("spec", "env", "n", "seed", "planner", "planning_time_s",
                                    "finish_rate", "safety_rate", "success_rate", "ttr")
    # a run of a spec file with named specs adds the team columns (others leave them out)
    assert tuple(field.name for field in fields(EpisodeRow)) == EPISODE_COLUMNS + TEAM_COLUMNS


def test_episodes_round_trip_exactly(tmp_path):
    rows = [episode(), episode(seed=1, ttr=None, success_rate=0.0),
            episode(seed=2, planning_time_s=np.float64(1 / 3), ttr=np.float32(0.1))]
    write_episodes(tmp_path / "episodes.csv", rows)
    assert read_episodes(tmp_path / "episodes.csv") == rows
    lines = (tmp_path / "episodes.csv").read_text().splitlines()
    assert lines[0] == ",".join(EPISODE_COLUMNS)
    assert lines[2] == (
        "seq,dubins,8,1,gnn-ode,0.30000000000000004,0.875,1.0,0.0,,0,gcbf+,stop,,,,0,")
    measured = episode(seed=3, plan_satisfied_rate=0.75, plan_length_m=12.5, outside_rate=0.0)
    write_episodes(tmp_path / "measured.csv", [measured])
    assert read_episodes(tmp_path / "measured.csv") == [measured]
    assert (tmp_path / "measured.csv").read_text().splitlines()[1].endswith(
        ",stop,0.75,12.5,0.0,0,")
    refined = episode(seed=4, refine=50)
    write_episodes(tmp_path / "refined.csv", [refined])
    assert read_episodes(tmp_path / "refined.csv") == [refined]
    assert refined.settings.endswith(" refine=50") and "refine" not in measured.settings


def test_episodes_are_written_in_canonical_order(tmp_path):
    rows = sweep() + [episode(n=2), episode(spec="branch", env="di")]
    random.Random(3).shuffle(rows)
    write_episodes(tmp_path / "episodes.csv", rows)
    read = read_episodes(tmp_path / "episodes.csv")
    assert [row.key for row in read] == sorted(row.key for row in rows)
    assert [row.n for row in read if row.spec == "seq" and row.planner == "gnn-ode"
            and row.seed == 0] == [2, 8, 16]  # numbers sort as numbers


@pytest.mark.parametrize("shards", [2, 3])
def test_merged_shards_are_byte_identical_to_one_run(tmp_path, shards):
    rows = sweep()
    write_episodes(tmp_path / "single.csv", rows)
    parts = []
    for shard in range(1, shards + 1):
        parts.append(tmp_path / f"part{shard}.csv")
        write_episodes(parts[-1], select_shard(rows, shard, shards))
    write_episodes(tmp_path / "merged.csv", merge_episode_files(parts[::-1]))
    assert (tmp_path / "merged.csv").read_bytes() == (tmp_path / "single.csv").read_bytes()


def test_merge_keeps_identical_duplicates_once(tmp_path):
    rows = sweep()
    write_episodes(tmp_path / "a.csv", rows[:10])
    write_episodes(tmp_path / "b.csv", rows[5:])
    assert merge_episode_files([tmp_path / "a.csv", tmp_path / "b.csv"]) == \
        sorted(rows, key=lambda row: row.key)


def test_merge_refuses_conflicting_duplicates(tmp_path):
    write_episodes(tmp_path / "a.csv", [episode(seed=4)])
    write_episodes(tmp_path / "b.csv", [episode(seed=4, success_rate=0.5)])
    with pytest.raises(EvalFileError, match=r"spec=seq env=dubins n=8 planner=gnn-ode seed=4 "
                                            r"is in .*a\.csv and in .*b\.csv"):
        merge_episode_files([tmp_path / "a.csv", tmp_path / "b.csv"])
    with pytest.raises(EvalFileError, match="seed=4 is twice in the rows to write"):
        write_episodes(tmp_path / "c.csv", [episode(seed=4), episode(seed=4, obstacles=8)])
    assert not (tmp_path / "c.csv").exists()


def test_done_keys():
    assert done_keys([episode(seed=3), episode(planner="milp")]) == {
        ("seq", "dubins", 8, "gnn-ode", 3), ("seq", "dubins", 8, "milp", 0)}


GOOD_ROW = ("seq,dubins,8,0,gnn-ode,0.5,1.0,1.0,1.0,1069.5,0,gcbf+,yield,1.0,14.25,0.0,0,"
            "obstacles+agents")


@pytest.mark.parametrize("text, message", [
    ("", r"episodes file .*bad\.csv is empty"),
    ("spec,env,n\n" + GOOD_ROW, r"bad\.csv:1: the header is spec,env,n, not the episodes"),
    (f"{GOOD_ROW}\n", r"bad\.csv:1: the header is seq,dubins"),
    ("HEADER\n" + GOOD_ROW + "\nseq,dubins,8,1,gnn-ode,fast,1.0,1.0,1.0,,0,gcbf+,stop,,,,0,",
     r"bad\.csv:3: column planning_time_s holds 'fast', not a number"),
    ("HEADER\n" + GOOD_ROW.replace(",8,", ",8.5,"), r"bad\.csv:2: column n holds '8\.5'"),
    ("HEADER\n\n" + GOOD_ROW + ",extra", r"bad\.csv:3: the row has 19 cells"),
    ("HEADER\n" + GOOD_ROW.replace(",1.0,14.25,", ",1.5,14.25,"),
     r"bad\.csv:2: column plan_satisfied_rate is 1\.5, but a rate is a fraction"),
    ("HEADER\n" + GOOD_ROW.replace(",1069.5,", ",nan,"), r"bad\.csv:2: column ttr is nan"),
    ("HEADER\n" + GOOD_ROW.replace("1.0,1.0,1.0", "1.0,87.5,1.0"),
     r"bad\.csv:2: column safety_rate is 87\.5, but a rate is a fraction"),
    ("HEADER\n" + GOOD_ROW.replace("gnn-ode", ""), r"bad\.csv:2: column planner is empty"),
    ('HEADER\n"seq', r"bad\.csv:2: not CSV"),
])
def test_malformed_episodes_files_name_file_and_line(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text.replace("HEADER", ",".join(EPISODE_COLUMNS)))
    with pytest.raises(EvalFileError, match=message):
        read_episodes(path)


def test_blank_lines_are_skipped_and_missing_file_is_a_mastl_error(tmp_path):
    path = tmp_path / "episodes.csv"
    path.write_text(",".join(EPISODE_COLUMNS) + "\n\n" + GOOD_ROW + "\n\n")
    assert [row.ttr for row in read_episodes(path)] == [1069.5]
    with pytest.raises(MastlError, match="does not exist"):
        read_episodes(tmp_path / "missing.csv")


def test_files_from_before_the_finished_agents_column_read_as_stop(tmp_path):
    path = tmp_path / "old.csv"
    legacy_row = GOOD_ROW.split(",yield,")[0]
    path.write_text(",".join(EPISODE_COLUMNS[:12]) + "\n" + legacy_row + "\n")
    (row,) = read_episodes(path)
    assert row.finished_agents == "stop" and row.controller == "gcbf+"
    assert row.plan_satisfied_rate is None and row.outside_rate is None and row.refine == 0
    with pytest.raises(EvalFileError, match="the row has 12 cells, but the header names 18"):
        path.write_text(",".join(EPISODE_COLUMNS) + "\n" + legacy_row + "\n")
        read_episodes(path)


def test_files_from_before_the_plan_measures_read_them_as_unknown(tmp_path):
    path = tmp_path / "old.csv"
    path.write_text(",".join(EPISODE_COLUMNS[:13]) + "\n" + GOOD_ROW.split(",1.0,14.25")[0]
                    + "\n")
    (row,) = read_episodes(path)
    assert row.finished_agents == "yield" and row.plan_length_m is None
    (summary,) = summarize_cells([row])
    assert summary.plan_satisfied_rate_mean is None and summary.success_rate_mean == 1.0
    with pytest.raises(EvalFileError, match="the header is"):
        path.write_text(",".join(EPISODE_COLUMNS[:11]) + "\n" + GOOD_ROW + "\n")
        read_episodes(path)


def test_detour_is_recorded_and_files_from_before_it_read_it_as_unknown(tmp_path):
    detoured = episode(detour="obstacles+agents")
    write_episodes(tmp_path / "new.csv", [detoured])
    assert read_episodes(tmp_path / "new.csv") == [detoured]
    assert detoured.settings.endswith(" detour=obstacles+agents")
    assert "detour" not in episode().settings
    old = tmp_path / "old.csv"
    old.write_text(",".join(EPISODE_COLUMNS[:-1]) + "\n" + GOOD_ROW.rsplit(",", 1)[0] + "\n")
    (row,) = read_episodes(old)
    assert row.detour == "" and row.refine == 0 and row.plan_length_m == 14.25
    # a file of named specs from before the column: its team columns follow refine
    team_row = GOOD_ROW.rsplit(",", 1)[0] + ",all,shuttle=4;survey=4"
    old.write_text(",".join(EPISODE_COLUMNS[:-1] + TEAM_COLUMNS) + "\n" + team_row + "\n")
    (row,) = read_episodes(old)
    assert (row.detour, row.subteam, row.team) == ("", "all", "shuttle=4;survey=4")
    (summary,) = summarize_cells([detoured])
    assert summary.detour == "obstacles+agents"


@pytest.mark.parametrize("other", [dict(controller="cbf-qp"), dict(finished_agents="yield"),
                                   dict(obstacles=8), dict(detour="obstacles")])
def test_a_cell_run_with_two_settings_is_refused(other):
    rows = [episode(seed=0), episode(seed=1, **other), episode(planner="milp", **other)]
    with pytest.raises(EvalFileError, match=r"spec=seq env=dubins n=8 planner=gnn-ode were "
                                            r"run with different settings"):
        summarize_cells(rows)
    assert len(summarize_cells(rows[:1] + rows[2:])) == 2  # one setting per cell is fine


# ----------------------------------------------------------------------------------- summary

def test_summaries_match_numpy():
    rows = sweep() + [episode(spec="cover", seed=0, ttr=None)]
    summaries = summarize_cells(rows)
    assert [s.cell for s in summaries] == sorted({row.cell for row in rows})
    for summary in summaries:
        cell = [row for row in rows if row.cell == summary.cell]
        assert summary.episodes == len(cell)
        times = [row.planning_time_s for row in cell]
        assert summary.planning_time_s_median == pytest.approx(np.median(times), rel=1e-12)
        ttrs = [row.ttr for row in cell if row.ttr is not None]
        assert summary.ttr_episodes == len(ttrs)
        for metric in ("planning_time_s", *RATES, "ttr"):
            values = ttrs if metric == "ttr" else [getattr(row, metric) for row in cell]
            if values:
                assert summary.mean(metric) == pytest.approx(np.mean(values), rel=1e-12)
            else:
                assert summary.mean(metric) is None
            if len(values) > 1:
                assert summary.std(metric) == pytest.approx(np.std(values, ddof=1), rel=1e-12)
            else:
                assert summary.std(metric) is None
    lone = next(s for s in summaries if s.spec == "cover")
    assert (lone.episodes, lone.ttr_episodes, lone.ttr_mean, lone.success_rate_std) == \
        (1, 0, None, None)


def test_summary_csv(tmp_path):
    summaries = summarize_cells(sweep() + [episode(spec="cover", ttr=None)])
    write_summary(tmp_path / "summary.csv", summaries)
    with open(tmp_path / "summary.csv", newline="") as handle:
        read = list(csv.DictReader(handle))
    assert tuple(read[0]) == SUMMARY_COLUMNS == tuple(f.name for f in fields(CellSummary))
    assert len(read) == len(summaries)
    for row, summary in zip(read, summaries):
        assert float(row["planning_time_s_mean"]) == summary.planning_time_s_mean
        assert int(row["obstacles"]) == summary.obstacles
        assert row["ttr_std"] == ("" if summary.ttr_std is None else repr(summary.ttr_std))
        assert (row["spec"], int(row["n"]), int(row["episodes"])) == \
            (summary.spec, summary.n, summary.episodes)


# ------------------------------------------------------------------------------------ shards

@pytest.mark.parametrize("shards", [1, 2, 3, 4, 7])
@pytest.mark.parametrize("count", [0, 1, 5, 20])
def test_select_shard_parts_are_disjoint_and_cover(shards, count):
    items = [("seq", 8, "gnn-ode", seed) for seed in range(count)]
    parts = [select_shard(items, shard, shards) for shard in range(1, shards + 1)]
    assert sorted(itertools.chain(*parts)) == sorted(items)
    assert max(map(len, parts)) - min(map(len, parts)) <= 1
    for shard, part in enumerate(parts, start=1):
        assert all(shard_of(items.index(item), shards) == shard for item in part)


def test_parse_shard():
    assert parse_shard("1/4") == (1, 4)
    assert parse_shard(" 4 / 4 ") == (4, 4)


@pytest.mark.parametrize("text, message", [
    ("0/4", "I runs from 1 to 4"), ("5/4", "does not exist"), ("1/0", "at least one"),
    ("a/b", "not of the form I/K"), ("3", "not of the form I/K"), ("-1/4", "not of the form"),
])
def test_bad_shards_are_refused(text, message):
    with pytest.raises(ShardError, match=message):
        parse_shard(text)
    assert issubclass(ShardError, MastlError)


def test_select_shard_refuses_a_missing_shard():
    with pytest.raises(ShardError, match="does not exist"):
        select_shard([1, 2, 3], 0, 2)


# ------------------------------------------------------------------------------------ charts

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("with_paper", [False, True])
def test_plot_summary_writes_pngs(tmp_path, with_paper):
    rows = sweep() + [replace(row, env="di") for row in sweep()[:6]]
    paper = load_paper_results() if with_paper else None
    written = plot_summary(summarize_cells(rows), tmp_path, paper=paper)
    assert written == [tmp_path / f"{env}_{metric}.png" for env in ("di", "dubins")
                       for metric in PLOT_METRICS]
    for path in written:
        assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 1000
    assert sorted(tmp_path.iterdir()) == sorted(written)  # no temporary files left
