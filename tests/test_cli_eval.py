"""mastl eval and eval-merge end to end through CliRunner, on a tiny spec and tiny models."""

import re
import subprocess
import sys
import textwrap

import pytest

from mastl_cli.io.eval_csv import EPISODE_COLUMNS, read_episodes
from tests.conftest import TINY_MODELS, invoke

pytestmark = [TINY_MODELS, pytest.mark.slow]


@pytest.fixture(scope="module")
def setup(tmp_path_factory, tiny_models):
    """A folder for this module's runs, and the options of a tiny sweep: TINY_SPEC, N = 2,
    two seeds, the tiny learned planners and the shared MILP, under the tiny controller."""
    root = tmp_path_factory.mktemp("eval")
    common = ["--env", "si", "--spec", tiny_models.spec, "--n", "2", "--seeds", "2",
              "--planner", "gnn-ode", "--planner", "ode", "--planner", "milp-shared",
              "--planner-root", tiny_models.planner_root, "--controller-checkpoint",
              tiny_models.controller, "--time-limit", "5", "--no-plots"]
    return root, common


def test_a_tiny_sweep_writes_episodes_summary_and_a_table(setup):
    root, common = setup
    out = root / "single"
    result = invoke("eval", *common, "--out", out)
    assert result.exit_code == 0, result.output
    rows = read_episodes(out / "episodes.csv")
    assert (out / "episodes.csv").read_text().splitlines()[0].split(",")[:10] == list(
        EPISODE_COLUMNS[:10])
    assert sorted((r.planner, r.seed) for r in rows) == [
        (p, s) for p in ("gnn-ode", "milp-shared", "ode") for s in (0, 1)]
    assert all(r.spec == "tiny" and r.n == 2 and r.planning_time_s > 0 for r in rows)
    assert all(r.plan_satisfied_rate in (0.0, 0.5, 1.0) and r.plan_length_m > 0
               and 0 <= r.outside_rate <= 1 for r in rows)
    # the shared MILP plan sits inside the regions: its waypoints satisfy the spec
    assert all(r.plan_satisfied_rate == 1.0 for r in rows if r.planner == "milp-shared")
    summary = (out / "summary.csv").read_text().splitlines()
    assert len(summary) == 1 + 3
    assert "plan_satisfied_rate_mean" in summary[0].split(",")
    assert "success (%)" in result.stdout and "milp-shared" in result.stdout
    # before it starts: the cells, and the MILP's worst case (one shared solve per cell)
    assert "cells to run" in result.stderr and "gnn-ode 2, ode 2, milp-shared 2" in result.stderr
    assert "milp-shared: 1 solves x 5 s limit: at most 0:05 of solving" in result.stderr
    # the same seeds are the same episodes for every planner: the shared MILP plan does not
    # depend on the starts, the learned ones do
    by_planner = {}
    for r in rows:
        by_planner.setdefault(r.planner, []).append(r)
    assert len(by_planner) == 3


def test_shards_merge_to_the_single_run_and_resume_skips_done_rows(setup):
    root, common = setup
    single = (root / "single" / "episodes.csv")
    if not single.exists():
        assert invoke("eval", *common, "--out", root / "single").exit_code == 0
    for part in (1, 2):
        result = invoke("eval", *common, "--shard", f"{part}/2", "--out", root / f"part{part}")
        assert result.exit_code == 0, result.output
    parts = [read_episodes(root / f"part{p}" / "episodes.csv") for p in (1, 2)]
    assert parts[0] and parts[1]
    assert not {r.key for r in parts[0]} & {r.key for r in parts[1]}
    result = invoke("eval-merge", root / "merged", root / "part1", root / "part2", "--no-plots")
    assert result.exit_code == 0, result.output
    merged = (root / "merged" / "episodes.csv").read_text()
    # planning times are measured, so they differ run to run; everything else is equal
    strip = lambda text: [line.split(",")[:5] + line.split(",")[6:]
                          for line in text.splitlines()]
    assert strip(merged) == strip(single.read_text())
    # resume: part 1's folder goes on with everything, keeping its rows as they are
    before = (root / "part1" / "episodes.csv").read_text().splitlines()
    result = invoke("eval", *common, "--out", root / "part1", "--resume")
    assert result.exit_code == 0, result.output
    after = (root / "part1" / "episodes.csv").read_text().splitlines()
    assert set(before) <= set(after) and len(after) == len(strip(single.read_text()))
    result = invoke("eval", *common, "--out", root / "part1")
    assert result.exit_code == 2 and "pass --resume" in result.stderr


def test_cells_shard_over_two_devices_with_equal_results(setup, tmp_path):
    root, common = setup
    dump = tmp_path / "hlo"
    script = textwrap.dedent(f"""
        import os, sys
        os.environ["XLA_FLAGS"] += (" --xla_force_host_platform_device_count=2"  # keep conftest's
                                    " --xla_dump_to={dump} --xla_dump_hlo_as_text")
        import jax
        assert len(jax.devices()) == 2
        from typer.testing import CliRunner
        from mastl_cli.cli.app import app
        args = ["eval"] + {[str(a) for a in common]!r} + ["--out", {str(tmp_path / "two")!r}]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, result.output
    """)
    subprocess.run([sys.executable, "-c", script], check=True)
    # each device runs its own episodes: no step waits on the other device (a reduction over
    # all episodes every step timed out in XLA's rendezvous on a busy CPU)
    rollouts = [p.read_text() for p in dump.glob("*follow_batch*after_optimizations.txt")]
    assert rollouts and not [t for t in rollouts if re.search(r"all-(reduce|gather)\(", t)]
    single = root / "single" / "episodes.csv"
    if not single.exists():
        assert invoke("eval", *common, "--out", root / "single").exit_code == 0
    strip = lambda rows: [(r.key, r.finish_rate, r.safety_rate, r.success_rate, r.ttr)
                          for r in rows]
    assert strip(read_episodes(tmp_path / "two" / "episodes.csv")) == strip(
        read_episodes(single))


def test_yielding_finished_agents_are_the_default_and_resume_refuses_another_setting(
        setup, tiny_models):
    root, _ = setup
    out = root / "yield"
    base = ["eval", "--env", "si", "--spec", tiny_models.spec, "--n", "2", "--seeds", "1",
            "--planner", "gnn-ode", "--planner-root", tiny_models.planner_root, "--no-plots"]
    gcbf = ["--controller-checkpoint", tiny_models.controller]
    result = invoke(*base, *gcbf, "--out", out)
    assert result.exit_code == 0, result.output
    rows = read_episodes(out / "episodes.csv")
    # and the learned controller behind the shield
    assert [(r.finished_agents, r.controller) for r in rows] == [("yield", "gcbf+shield")]
    assert [r.detour for r in rows] == ["obstacles+agents"]  # the learned kinds' default
    before = (out / "episodes.csv").read_text()
    for other in ([*gcbf, "--finished-agents", "stop"],
                  ["--controller", "nominal", "--finished-agents", "yield"],
                  [*gcbf, "--no-detour"]):
        result = invoke(*base, *other, "--out", out, "--resume")
        assert result.exit_code == 2, result.output
        assert "holds episodes run with" in result.stderr
        assert "choose another --out" in result.stderr
        assert (out / "episodes.csv").read_text() == before
    # the same detour, asked for by name, resumes (it had been refused whenever not the default)
    detoured = root / "detoured"
    assert invoke(*base, *gcbf, "--detour", "--detour-agents", "--out", detoured).exit_code == 0
    result = invoke(*base, "--seeds", "2", *gcbf, "--detour", "--detour-agents", "--out",
                    detoured, "--resume")  # the last --seeds counts
    assert result.exit_code == 0, result.output
    assert [(r.seed, r.detour) for r in read_episodes(detoured / "episodes.csv")] == [
        (0, "obstacles+agents"), (1, "obstacles+agents")]
    # a file from before the detour column cannot say what its episodes detoured round
    old = root / "old"
    old.mkdir()
    lines = before.splitlines()
    (old / "episodes.csv").write_text("\n".join(
        [lines[0].removesuffix(",detour")] + [line.rsplit(",", 1)[0] for line in lines[1:]])
        + "\n")
    result = invoke(*base, *gcbf, "--out", old, "--resume")
    assert result.exit_code == 2 and "before mastl recorded the detour" in result.stderr
    result = invoke(*base, *gcbf, "--finished-agents", "sideways", "--out", root / "bad")
    assert result.exit_code == 2 and "yield, stop" in result.stderr
    assert not (root / "bad").exists()
