"""mastl train and mastl plan through CliRunner, on a tiny spec, controller and planner."""

import dataclasses
import json
import shlex

import jax
import numpy as np
import pytest
import yaml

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
    words = shlex.split(metadata["command"])
    assert words[words.index("--set"):][:4] == ["--set", "goal_radius=0.4", "--set",
                                                "training.also_n_agents=[6]"]
    training = metadata["training"]
    # the recipe's settings, then the options and --set over them
    assert training["robustness_trace"] == "reach" and training["lambda_stl"] == 2.0
    assert training["goal_radius"] == 0.4 and training["also_n_agents"] == [6]
    assert training["plan_robustness_target"] == 0.35 and training["lambda_length"] == 0.05
    assert training["steps"] == 3 and metadata["network"]["gnn"]["width"] == 8
    # what the recipe leaves out keeps PlannerTrainConfig's defaults, not the default recipe's
    assert training["lambda_workspace"] == PlannerTrainConfig().lambda_workspace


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
    # region scale 0.3 of the unit boxes: a margin of 0.35 beyond 0.1; the best is 0.5
    assert min(plan["plan_robustness"]) >= 0.45 and "plan_satisfied_rate 1.000" in result.stderr
    assert np.asarray(plan["waypoints"]).shape == (2, 5, 2)
    shared = json.loads(invoke("plan", spec, "--env", "dubins", "--n", "3", "--planner",
                               "milp-shared").stdout)
    assert shared["waypoints"][0] == shared["waypoints"][2]
    ball = tmp_path / "ball.stl"
    ball.write_text(TINY_SPEC.replace("box(center=(0, 0), size=1.0)",
                                      "ball(center=(0, 0), radius=0.5)"))
    result = invoke("plan", ball, "--env", "dubins", "--n", "2", "--planner", "milp")
    assert result.exit_code == 2 and "cannot encode ball regions" in result.stderr
    # an avoided box is kept --margin away (beyond 0.1) on the spec's own regions
    avoid = tmp_path / "avoid.stl"
    avoid.write_text(TINY_SPEC.replace("spec = ", "region K = box(center=(1, 1), size=0.6)\n"
                                                 "spec = always not in(K) and "))
    plan = json.loads(invoke("plan", avoid, "--env", "dubins", "--n", "2", "--planner", "milp",
                             "--margin", "0.2").stdout)
    assert min(plan["plan_robustness"]) >= 0.3 - 1e-6
    long = tmp_path / "long.stl"
    long.write_text(TINY_SPEC.replace("const T = 4", "const T = 90000"))
    result = invoke("plan", long, "--env", "dubins", "--n", "1", "--planner", "milp")
    assert result.exit_code == 2 and "above the limit of 200,000 rows" in result.stderr
    assert "--max-rows" in result.stderr and "Traceback" not in result.output


def test_the_default_recipe_and_any_planner_metadata_are_valid_recipes(trained):
    from mastl_cli.envs import get_env
    from mastl_cli.planning.train_planner import DEFAULT_RECIPE, recipe_configs

    env = get_env("si")
    network, training = recipe_configs(env, None, {}, [])
    recipe = yaml.safe_load(DEFAULT_RECIPE.read_text())
    for name, value in recipe["training"].items():
        assert tuple(np.atleast_1d(getattr(training, name))) == tuple(np.atleast_1d(value))
    assert network.step_scale == recipe["network"]["step_scale"]
    # a checkpoint's metadata.json trains the same settings again
    _, _, planner = trained
    metadata = json.loads((planner / "metadata.json").read_text())
    network, training = recipe_configs(env, planner / "metadata.json", {}, [])
    assert dataclasses.asdict(training) == {**metadata["training"], "also_n_agents": (6,),
                                            "separation_ramp": (0.5, 0.8),
                                            "length_ramp": (0.0, 0.0),
                                            "crowd_ramp": (0.0, 0.0)}
    assert network.gnn.width == 8


@pytest.mark.parametrize("setting, message", [
    (["--set", "bogus=1"], "--set bogus: there is no setting 'bogus'"),
    (["--set", "lambda_length"], "must be KEY=VALUE"),
    (["--set", "network.gnn.depth=2"], "network.gnn has no setting 'depth'"),
    (["--set", "lambda_length=fast"], "training.lambda_length must be a float"),
    (["--set", "lambda_length=-1"], "loss weights must be >= 0; lambda_length"),
])
def test_bad_settings_are_one_sentence_and_write_nothing(trained, tmp_path, setting, message):
    spec, controller, _ = trained
    out = tmp_path / "planner"
    result = invoke("train", spec, "--env", "si", *setting, "--controller-checkpoint",
                    controller, "--out", out)
    assert result.exit_code == 2, result.output
    assert message in result.stderr and "Traceback" not in result.output
    assert not out.exists()
    recipe = tmp_path / "bad.yaml"
    recipe.write_text("training: {lambda_lenght: 0.1}\n")
    result = invoke("train", spec, "--env", "si", "--recipe", recipe, "--out", out)
    assert result.exit_code == 2 and "training has no setting 'lambda_lenght'" in result.stderr


def test_plan_refine_is_recorded_timed_and_never_lowers_robustness(trained):
    spec, _, planner = trained
    common = ("plan", spec, "--env", "si", "--n", "4", "--seed", "2", "--checkpoint", planner,
              "--repeats", "1")
    plain = json.loads(invoke(*common, "--refine", "0").stdout)
    assert json.loads(invoke(*common).stdout)["refine"] == 50  # the default
    refined = invoke(*common, "--refine", "20")
    assert refined.exit_code == 0, refined.output
    refined = json.loads(refined.stdout)
    assert plain["refine"] == 0 and refined["refine"] == 20
    assert all(r >= p for r, p in zip(refined["plan_robustness"], plain["plan_robustness"]))
    assert refined["waypoints"] != plain["waypoints"]
    result = invoke("plan", spec, "--env", "si", "--n", "2", "--planner", "milp", "--refine",
                    "5")
    assert result.exit_code == 2 and "--refine are for the learned planners" in result.stderr
