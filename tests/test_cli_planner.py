"""mastl train and mastl plan through CliRunner, on a tiny spec, controller and planner."""

import json

import jax
import numpy as np
import pytest

from mastl_cli.cli.app import app
from mastl_cli.control import get_controller
from mastl_cli.dsl import parse_spec
from mastl_cli.envs import get_env
from mastl_cli.io.checkpoint import load_checkpoint
from mastl_cli.nn.gnn import GnnConfig
from mastl_cli.planning.planner import PlannerConfig
from mastl_cli.planning.train_planner import PlannerTrainConfig, run_planner_training
from tests.conftest import TINY_MODELS, TINY_SPEC, invoke

pytestmark = [TINY_MODELS, pytest.mark.slow]


@pytest.fixture(scope="module")
def trained(tiny_models):
    """TINY_SPEC, the tiny GCBF+ controller and the GNN-ODE planner `mastl train` made for the
    spec through it with every recipe option (tests/conftest.py: tiny_models)."""
    return tiny_models.spec, tiny_models.controller, tiny_models.planner("gnn-ode")


def test_train_writes_a_checkpoint_bound_to_the_spec(trained):
    spec, _, planner = trained
    metadata = json.loads((planner / "metadata.json").read_text())
    assert metadata["kind"] == "planner" and metadata["env"] == "si"
    assert metadata["spec"]["sha256"] == parse_spec(spec.read_text()).sha256
    assert metadata["network"]["kind"] == "gnn-ode" and metadata["iterations_done"] == 3
    assert metadata["command"].startswith("mastl train")
    assert metadata["training"]["separation_ramp"] == [0.5, 0.8]
    assert "--separation-ramp 0.5 0.8" in metadata["command"]
    training = metadata["training"]
    assert training["robustness_trace"] == "reach" and training["lambda_stl"] == 2.0
    assert training["goal_radius"] == 0.4 and training["also_n_agents"] == [6]
    assert training["plan_robustness_target"] == 0.35


def test_plan_json_is_deterministic_and_fits_any_n(trained, tmp_path):
    spec, _, planner = trained
    texts = []
    for _ in range(2):
        result = invoke("plan", spec, "--env", "si", "--n", "5", "--seed", "7", "--checkpoint",
                        planner, "--repeats", "2")
        assert result.exit_code == 0, result.output
        texts.append(json.loads(result.stdout))
    assert texts[0]["waypoints"] == texts[1]["waypoints"]
    assert np.asarray(texts[0]["waypoints"]).shape == (5, 5, 2)
    assert texts[0]["planner"] == "gnn-ode" and texts[0]["planning_time_s"] > 0
    assert texts[0]["agent_status"] == ["ok"] * 5
    robustness = np.asarray(texts[0]["plan_robustness"])
    assert robustness.shape == (5,) and np.isfinite(robustness).all()
    steps = np.diff(np.asarray(texts[0]["waypoints"]), axis=1)
    np.testing.assert_allclose(texts[0]["plan_length_m"],
                               np.linalg.norm(steps, axis=-1).sum(axis=1), rtol=1e-6)
    assert f"plan_satisfied_rate {np.mean(robustness > 0):.3f}" in result.stderr
    other_seed = invoke("plan", spec, "--env", "si", "--n", "5", "--seed", "8", "--checkpoint",
                        planner, "--repeats", "1")
    assert json.loads(other_seed.stdout)["waypoints"] != texts[0]["waypoints"]
    out = tmp_path / "plan.json"
    result = invoke("plan", spec, "--env", "si", "--n", "12", "--checkpoint", planner, "-o", out,
                    "--repeats", "1")
    assert result.exit_code == 0 and result.stdout == ""
    assert np.asarray(json.loads(out.read_text())["waypoints"]).shape == (12, 5, 2)


def test_simulate_reports_metrics_of_a_learned_plan(trained, tmp_path):
    spec, controller, planner = trained
    out = tmp_path / "plan.json"
    assert invoke("plan", spec, "--env", "si", "--n", "3", "--checkpoint", planner, "-o", out,
                  "--repeats", "1").exit_code == 0
    result = invoke("simulate", out, "--controller-checkpoint", controller, "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["pairs"] == 3 and 0 <= data["success_rate"] <= data["safety_rate"] <= 1


def test_a_checkpoint_for_another_spec_or_env_is_refused(trained, tmp_path):
    spec, _, planner = trained
    edited = tmp_path / "tiny.stl"
    edited.write_text(spec.read_text().replace("eventually[2, T]", "eventually[1, T]"))
    result = invoke("plan", edited, "--env", "si", "--n", "3", "--checkpoint", planner)
    assert result.exit_code == 2
    assert "was trained for spec" in result.stderr and "not for" in result.stderr
    assert "Traceback" not in result.output
    result = invoke("plan", spec, "--env", "di", "--n", "3", "--checkpoint", planner)
    assert result.exit_code == 2 and "trained for env 'si', not 'di'" in result.stderr
    result = invoke("plan", spec, "--env", "si", "--n", "3", "--checkpoint", planner,
                    "--planner", "ode")
    assert result.exit_code == 2 and "is a gnn-ode planner, not ode" in result.stderr
    result = invoke("plan", spec, "--env", "si", "--n", "3")  # nothing shipped for 'tiny'
    assert result.exit_code == 2 and "no gnn-ode planner is shipped for spec 'tiny'" in \
        result.stderr


def test_resume_continues_bit_for_bit(tmp_path):
    env = get_env("si")
    spec = parse_spec(TINY_SPEC, "tiny.stl")
    controller, weights = get_controller("nominal", env)
    planner = PlannerConfig(gnn=GnnConfig(width=8, layers=2))
    config = PlannerTrainConfig(n_agents=3, batch_size=2, steps=4)
    record = {"directory": "nominal"}
    straight = run_planner_training(env, spec, planner, config, controller, weights, record,
                                    tmp_path / "straight")
    calls = iter(range(100))
    run_planner_training(env, spec, planner, config, controller, weights, record,
                         tmp_path / "split", should_stop=lambda: next(calls) >= 2)
    assert load_checkpoint(tmp_path / "split", kind="planner")[1]["iterations_done"] == 2
    resumed = run_planner_training(env, spec, planner, config, controller, weights, record,
                                   tmp_path / "split", resume=True)
    for a, b in zip(jax.tree.leaves(straight.weights), jax.tree.leaves(resumed.weights)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = PlannerTrainConfig(n_agents=3, batch_size=2, steps=5)
    with pytest.raises(Exception, match="training"):
        run_planner_training(env, spec, planner, other, controller, weights, record,
                             tmp_path / "split", resume=True)


def test_milp_plans_carry_each_agents_status(tmp_path):
    spec = tmp_path / "tiny.stl"
    spec.write_text(TINY_SPEC)
    result = invoke("plan", spec, "--env", "dubins", "--n", "2", "--planner", "milp",
                    "--time-limit", "5")
    assert result.exit_code == 0, result.output
    plan = json.loads(result.stdout)
    assert plan["agent_status"] == ["optimal", "optimal"] and plan["planner"] == "milp"
    # planned in regions shrunk to 0.3, scored on the spec's own: well inside, so satisfied
    assert min(plan["plan_robustness"]) > 0 and "plan_satisfied_rate 1.000" in result.stderr
    assert np.asarray(plan["waypoints"]).shape == (2, 5, 2)
    shared = json.loads(invoke("plan", spec, "--env", "dubins", "--n", "3", "--planner",
                               "milp-shared").stdout)
    assert shared["waypoints"][0] == shared["waypoints"][2]
    ball = tmp_path / "ball.stl"
    ball.write_text(TINY_SPEC.replace("box(center=(0, 0), size=1.0)",
                                      "ball(center=(0, 0), radius=0.5)"))
    result = invoke("plan", ball, "--env", "dubins", "--n", "2", "--planner", "milp")
    assert result.exit_code == 2 and "cannot encode ball regions" in result.stderr


def test_train_option_defaults_are_the_configs_defaults():
    # the CLI spells its defaults out (it imports the planning layer only when it runs), so
    # this keeps them from drifting away from PlannerTrainConfig's and PlannerConfig's
    import typer.main

    options = {p.name: p.default for p in typer.main.get_command(app).commands["train"].params}
    training, network = PlannerTrainConfig(), PlannerConfig()
    assert not options["also_n"] and not training.also_n_agents
    fields = {"n_agents": "n_agents", "obstacles": "n_obstacles",
              "achievability": "achievability", "stl_weight": "lambda_stl",
              "separation": "lambda_sep", "separation_distance": "separation_distance",
              "separation_ramp": "separation_ramp", "parking_distance": "parking_distance",
              "parking_weight": "lambda_park", "robustness_target": "robustness_target",
              "robustness_trace": "robustness_trace", "reach_radius": "goal_radius",
              "plan_robustness_target": "plan_robustness_target",
              "temperature": "temperature", "operator": "operator", "seed": "seed"}
    for option, field in fields.items():
        assert tuple(np.atleast_1d(options[option])) == tuple(
            np.atleast_1d(getattr(training, field))), option
    assert options["width"] == network.gnn.width
    assert options["step_scale"] == network.step_scale
    assert options["graph_radius"] == network.graph_radius
    assert options["planner"] == network.kind
