"""`mastl simulate` and `mastl render` through CliRunner, on hand-written plans."""

import csv
import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest
from mcap.reader import make_reader
from PIL import Image

from mastl_cli.envs import get_env
from mastl_cli.io.plan_json import Plan, plan_to_dict, plan_to_json
from tests.conftest import invoke

ROOT = Path(__file__).resolve().parent.parent
def make_plan(env_name="si", n=3, seed=0, length=None, obstacles=0) -> Plan:
    """A plan whose waypoints walk each agent through A, B, C of specs/seq.stl."""

    env = get_env(env_name)
    params = dataclasses.replace(env.params, n_obstacles=obstacles)
    state = env.reset(jax.random.PRNGKey(seed), params, n)
    text = (ROOT / "specs" / "seq.stl").read_text()
    centers = np.array([[0.0, 0.0]] * 5 + [[2.0, 2.0]] * 5 + [[2.0, 0.0]] * 6)
    if length is not None:
        centers = centers[: length + 1]
    rng = np.random.default_rng(seed)
    waypoints = centers[None] + rng.uniform(-0.3, 0.3, size=(n,) + centers.shape)
    return Plan(spec_path="specs/seq.stl", spec_text=text, env=env_name, seed=seed,
                interval=20, planner="hand", area_size=4.0,
                obstacle_centers=np.asarray(state.obstacles.centers),
                obstacle_half_sizes=np.asarray(state.obstacles.half_sizes),
                obstacle_angles=np.asarray(state.obstacles.angles),
                start_states=np.asarray(state.agents), waypoints=waypoints,
                planning_time_s=0.0)


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("plans") / "plan.json"
    path.write_text(plan_to_json(make_plan("dubins", n=3, obstacles=2)))
    return path


@pytest.mark.slow
def test_simulate_json_metrics_and_outputs(plan_file, tmp_path):
    run_csv, run_mcap = tmp_path / "run.csv", tmp_path / "run.mcap"
    result = invoke("simulate", plan_file, "--json", "--csv", run_csv, "--mcap", run_mcap,
                    "--every", "10")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    for key in ("finish_rate", "safety_rate", "success_rate", "ttr"):
        assert key in data
    assert data["pairs"] == 3 and len(data["agents"]) == 3
    horizon = 5 * 20 * 15
    with run_csv.open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["step", "time", "agent", "x", "y", "theta", "v", "waypoint"]
    assert len(rows) == 1 + 3 * (horizon + 1)
    with run_mcap.open("rb") as handle:
        reader = make_reader(handle)
        counts = {}
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        metadata = {record.name: record.metadata for record in reader.iter_metadata()}
    assert counts["/agents"] == len(range(0, horizon + 1, 10)) + (horizon % 10 != 0)
    assert counts["/regions"] == 1
    assert metadata["mastl"]["env"] == "dubins"
    assert metadata["mastl"]["spec_sha256"] == json.loads(plan_file.read_text())["spec"]["sha256"]


def _motion_after_finishing(run_csv) -> list[float]:
    """For each agent that finished: how far it moved after the step it finished at."""
    with run_csv.open() as handle:
        rows = list(csv.DictReader(handle))
    moved = []
    for agent in sorted({row["agent"] for row in rows}):
        after = np.array([[float(row["x"]), float(row["y"])] for row in rows
                          if row["agent"] == agent and int(row["waypoint"]) == 16])
        if len(after):
            moved.append(float(np.linalg.norm(after - after[0], axis=-1).max()))
    return moved


def test_finished_agents_stop_or_keep_station(plan_file, tmp_path):
    motion = {}
    for mode in ("stop", "yield"):
        run_csv, run_mcap = tmp_path / f"{mode}.csv", tmp_path / f"{mode}.mcap"
        result = invoke("simulate", plan_file, "--json", "--finished-agents", mode,
                        "--csv", run_csv, "--mcap", run_mcap, "--every", "100")
        assert result.exit_code == 0, result.output
        motion[mode] = _motion_after_finishing(run_csv)
        with run_mcap.open("rb") as handle:
            metadata = {r.name: r.metadata for r in make_reader(handle).iter_metadata()}
        assert metadata["mastl"]["finished_agents"] == mode
    assert motion["stop"] and max(motion["stop"]) == 0.0
    # the controller goes on steering a yielding agent to the waypoint it reached within r_goal
    assert motion["yield"] and max(motion["yield"]) > 0.01
    result = invoke("simulate", plan_file, "--finished-agents", "park")
    assert result.exit_code == 2 and "yield, stop" in result.stderr


def test_simulate_is_deterministic(plan_file):
    first = invoke("simulate", plan_file, "--json").stdout
    assert first == invoke("simulate", plan_file, "--json").stdout


def test_simulate_table(plan_file):
    result = invoke("simulate", plan_file)
    assert result.exit_code == 0 and "success rate" in result.stdout


@pytest.mark.slow
def test_render_run_and_plan(plan_file, tmp_path):
    run_mcap = tmp_path / "run.mcap"
    assert invoke("simulate", plan_file, "--mcap", run_mcap, "--every", "25").exit_code == 0
    for source, out in ((run_mcap, tmp_path / "run.png"), (plan_file, tmp_path / "plan.png"),
                        (run_mcap, tmp_path / "run.gif")):
        result = invoke("render", source, "--out", out)
        assert result.exit_code == 0, result.output
        with Image.open(out) as image:
            assert image.size[0] > 100
            if out.suffix == ".gif":
                assert image.n_frames > 1


def _edited(plan_file, tmp_path, change):
    data = json.loads(plan_file.read_text())
    change(data)
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(env="si"), "another env"),
    (lambda d: d.update(env="boat"), "unknown env 'boat'"),
    (lambda d: d.update(waypoints=d["waypoints"][:2]), "'waypoints' must have shape [3][16][2]"),
    (lambda d: d.update(format="other"), "is not a mastl plan"),
    (lambda d: d.update(version=7), "version 7"),
    (lambda d: d["spec"].update(text=d["spec"]["text"] + "#"), "edited by hand"),
    (lambda d: d.pop("start_states"), "has no 'start_states'"),
    (lambda d: d.update(plan_robustness=[0.1]), "'plan_robustness' must have shape [3]"),
])
def test_bad_plan_is_one_sentence(plan_file, tmp_path, change, message):
    out = tmp_path / "run.csv"
    result = invoke("simulate", _edited(plan_file, tmp_path, change), "--csv", out)
    assert result.exit_code == 2, result.output
    assert message in result.stderr and "Traceback" not in result.output
    assert not out.exists()


def test_missing_and_unwritable_paths(plan_file, tmp_path):
    result = invoke("simulate", tmp_path / "nope.json")
    assert result.exit_code == 2 and "does not exist" in result.stderr
    result = invoke("simulate", plan_file, "--csv", tmp_path / "no" / "dir" / "run.csv")
    assert result.exit_code == 2 and "does not exist" in result.stderr
    not_json = tmp_path / "bad.json"
    not_json.write_text("{")
    result = invoke("simulate", not_json)
    assert result.exit_code == 2 and "is not JSON" in result.stderr
    result = invoke("render", plan_file, "--out", tmp_path / "plan.gif")
    assert result.exit_code == 2
    assert not (tmp_path / "plan.gif").exists()
    leftovers = [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_plan_json_round_trip():
    from mastl_cli.io.plan_json import plan_from_dict

    plan = make_plan("di", n=2, obstacles=1)
    again = plan_from_dict(json.loads(plan_to_json(plan)))
    assert plan_to_dict(again) == plan_to_dict(plan)
    assert again.length == 15 and again.n_agents == 2
    assert again.plan_robustness is None  # optional: plans written before it still read
    measured = dataclasses.replace(plan, plan_robustness=(0.25, float("-inf")),
                                   plan_length_m=(3.5, 0.0), agent_status=("ok", "ok"))
    data = json.loads(plan_to_json(measured))
    assert data["plan_robustness"] == [0.25, -1e6] and data["plan_length_m"] == [3.5, 0.0]
    assert plan_from_dict(data).plan_robustness == (0.25, -1e6)
