"""train-controller, eval-controller and simulate --controller through CliRunner."""

import json

import pytest

from mastl_cli.io.plan_json import plan_to_json
from tests.conftest import TINY_MODELS, invoke

pytestmark = [TINY_MODELS, pytest.mark.slow]


@pytest.fixture(scope="module")
def checkpoint(tiny_models):
    """`mastl train-controller --env si --recipe R --steps 2 --width 8 --obstacles 1`'s output,
    R giving 3 agents, 1 crowded episode, 50 iterations and cone_reach 3.5."""
    return tiny_models.controller


def test_checkpoint_files_and_metadata(checkpoint):
    names = sorted(p.name for p in checkpoint.iterdir())
    assert names == ["metadata.json", "train_state.npz", "weights.npz"]
    metadata = json.loads((checkpoint / "metadata.json").read_text())
    assert metadata["kind"] == "controller/gcbf+" and metadata["env"] == "si"
    assert metadata["training"]["iterations"] == 2 and metadata["network"]["head_width"] == 8
    assert metadata["network"]["gnn"] == {"width": 8, "layers": 1}
    assert metadata["network"]["cone_reach"] == 3.5
    assert metadata["network"]["label_horizon"] == 1  # si's default, kept by the recipe
    training = metadata["training"]
    assert (training["n_agents"], training["n_obstacles"], training["crowded_envs"]) == (3, 1, 1)
    assert metadata["command"].startswith("mastl train-controller")
    assert "CPU cores" in metadata["hardware"] and "jax" in metadata["hardware"]


def test_eval_controller_json_keys(checkpoint):
    for extra in (["--controller-checkpoint", checkpoint], ["--controller", "nominal"],
                  ["--controller", "gcbf+qp", "--controller-checkpoint", checkpoint],
                  ["--controller", "cbf-qp"]):
        result = invoke("eval-controller", "--env", "si", "--n", "4", "--seeds", "2",
                        "--max-steps", "40", "--json", *extra)
        assert result.exit_code == 0, result.output
        data = json.loads(result.stdout)
        for key in ("safety_rate", "finish_rate", "success_rate", "finish_ever_rate",
                    "deadlock_rate"):
            assert 0.0 <= data[key] <= 1.0
        assert data["finish_ever_rate"] >= data["finish_rate"]
        assert data["goals"] == "random"
        # null where most agents never come within the sensing radius of another, as may
        # happen to detoured agents in 40 steps; the nominal controller is never detoured
        distance = data["min_distance_p5"]
        assert (distance is None and "nominal" not in extra) or 0.0 < distance <= 0.5
    assert data["controller"] == "cbf-qp"


def test_eval_controller_crowd_test_puts_goals_in_the_regions():
    result = invoke("eval-controller", "--env", "si", "--controller", "nominal", "--n", "16",
                    "--area", "4", "--obstacles", "0", "--seeds", "2", "--max-steps", "600",
                    "--goals", "regions", "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    # the nominal controller reaches every goal, and crowded goals make it collide
    assert data["goals"] == "regions" and data["finish_rate"] == 1.0 and data["safety_rate"] < 1
    result = invoke("eval-controller", "--env", "si", "--goals", "boxes", "--seeds", "1")
    assert result.exit_code == 2 and "--goals must be one of random, regions" in result.stderr


@pytest.mark.parametrize("text, message", [
    ("training: {n_agent: 3}", "training has no setting 'n_agent'"),
    ("network: {cone_reach: far}", "network.cone_reach must be a float"),
    ("network: {gnn: {depth: 2}}", "network.gnn has no setting 'depth'"),
    ("env: dubins", "is for env 'dubins'; pass --env dubins"),
    ("trainng: {}", "unknown key 'trainng'"),
    ("training: [1, 2", "not valid YAML (line 2, column 1): expected ',' or ']'"),
    ("training: {crowded_envs: 20}", "crowded_envs must be between 0 and n_envs (16)"),
])
def test_bad_recipes_are_one_sentence(tmp_path, text, message):
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text(text + "\n")
    result = invoke("train-controller", "--env", "si", "--recipe", recipe, "--out",
                    tmp_path / "out")
    assert result.exit_code == 2 and message in result.stderr, result.output
    assert not (tmp_path / "out").exists()


def test_wrong_env_and_bad_resume_are_one_sentence(checkpoint):
    result = invoke("eval-controller", "--env", "dubins", "--seeds", "1", "--max-steps", "5",
                    "--controller-checkpoint", checkpoint)
    assert result.exit_code == 2 and "trained for env 'si', not 'dubins'" in result.stderr
    result = invoke("train-controller", "--env", "si", "--resume", checkpoint, "--steps", "9")
    assert result.exit_code == 2 and "keeps it" in result.stderr
    result = invoke("train-controller", "--env", "si", "--resume", checkpoint, "--recipe",
                    checkpoint / "metadata.json")
    assert result.exit_code == 2 and "leave out --recipe" in result.stderr
    result = invoke("eval-controller", "--env", "si", "--controller", "nominal", "--seeds", "1",
                    "--controller-checkpoint", checkpoint)
    assert result.exit_code == 2 and "is for gcbf+" in result.stderr


def test_simulate_with_the_learned_controller(checkpoint, tmp_path):
    from tests.test_cli_simulate import make_plan

    plan = tmp_path / "plan.json"
    plan.write_text(plan_to_json(make_plan("si", n=2, length=3)))
    outputs = {}
    for kind in ("gcbf+", "gcbf+qp"):
        result = invoke("simulate", plan, "--json", "--controller", kind,
                        "--controller-checkpoint", checkpoint)
        assert result.exit_code == 0, result.output
        outputs[kind] = json.loads(result.stdout)
        assert outputs[kind]["pairs"] == 2
