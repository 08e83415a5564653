"""Teams with different tasks: named specs, --team compositions, each agent scored on its own
spec, per-subteam metrics, and the plan, CSV and MCAP files that carry each agent's spec."""

import csv
import json
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.dsl import load_spec, parse_spec
from mastl_cli.dsl.team import agent_specs, even_split, parse_team, subteams
from mastl_cli.errors import SpecTeamError
from mastl_cli.io.eval_csv import read_episodes
from mastl_cli.io.mcap_log import read_run_mcap
from mastl_cli.io.plan_json import PlanError, plan_from_dict, plan_spec, read_plan
from mastl_cli.stl import compile_agents, compile_spec
from tests.conftest import invoke

ROOT = Path(__file__).resolve().parent.parent
CREWS = ROOT / "specs" / "crews.stl"
THREE = """plan length = 4, interval = 5
region A = box(center=(0, 0), size=1)
region B = box(center=(2, 2), size=1)
spec first = eventually in(A)
spec second = always[0, 2] in(B)
spec third = eventually in(B) and eventually in(A)
"""


def test_even_split_gives_the_remainder_to_the_first_names():
    assert even_split(("a", "b", "c"), 8) == {"a": 3, "b": 3, "c": 2}
    assert even_split(("a", "b"), 1) == {"a": 1, "b": 0}
    team = parse_spec(THREE, "three.stl")
    assert agent_specs(team, 5) == ("first", "first", "second", "second", "third")
    # agents take the specs in order of their index; the file's order, not --team's
    assert agent_specs(team, 4, "third=1,first=3") == ("first",) * 3 + ("third",)
    assert parse_team("second=2", team) == {"first": 0, "second": 2, "third": 0}
    assert agent_specs(load_spec(ROOT / "specs" / "seq.stl"), 4) is None


@pytest.mark.parametrize("text, message", [
    ("first=1,second=1", "add up to 2, not to the 3 agents"),
    ("first=3,crew=0", "names 'crew', which three.stl does not define (its named specs: "
                       "first, second, third)"),
    ("first:3", "'first:3' is not of that form"),
    ("first=-1,second=4", "'first=-1' is not of that form"),
    ("first=1,first=2", "gives 'first' twice"),
])
def test_a_wrong_team_is_one_sentence(text, message):
    with pytest.raises(SpecTeamError, match=re.escape(message)):
        agent_specs(parse_spec(THREE, "three.stl"), 3, text)


def test_team_on_a_file_with_one_spec_is_refused():
    with pytest.raises(SpecTeamError, match="one spec for every agent"):
        agent_specs(load_spec(ROOT / "specs" / "seq.stl"), 3, "a=3")


def test_subteams_are_all_then_each_spec():
    assert subteams(("b", "a", "b"), 3) == {"all": [0, 1, 2], "b": [0, 2], "a": [1]}
    assert subteams(None, 2) == {"all": [0, 1]}
    with pytest.raises(Exception, match="'all' is reserved"):
        parse_spec(THREE.replace("spec third", "spec all"))


def test_each_agent_is_scored_on_its_own_spec_jitted_and_batched():
    team = parse_spec(THREE, "three.stl")
    names = ("third", "first", "second", "first")
    compiled = compile_agents(team, names)
    rng = np.random.default_rng(0)
    plans = jnp.asarray(rng.uniform(-0.5, 2.5, (3, 4, 5, 2)), jnp.float32)  # [B, N, T+1, 2]
    # each member on its own agents' plans, exact and smooth, one jitted call per member
    members = {name: jax.jit(lambda p, name=name: jnp.stack([
        compile_spec(team.member(name)).robustness(p),
        compile_spec(team.member(name)).robustness(p, 10.0)])) for name in set(names)}
    expected = np.stack([members[name](plans[:, i]) for i, name in enumerate(names)], axis=-1)
    both = jax.jit(lambda p: jnp.stack([compiled.robustness(p), compiled.robustness(p, 10.0)]))
    np.testing.assert_allclose(both(plans), expected, rtol=1e-6)
    # an agent's robustness depends on its own waypoints only, and its gradient is finite
    gradient = jax.jit(jax.grad(lambda p: compiled.robustness(p, 10.0)[0, 0]))(plans)
    assert bool(jnp.all(jnp.isfinite(gradient)))
    assert float(jnp.abs(gradient[0, 0]).max()) > 0
    assert float(jnp.abs(gradient[0, 1:]).max()) == 0.0 and float(jnp.abs(gradient[1:]).max()) == 0


@pytest.fixture(scope="module")
def team_run(tmp_path_factory):
    """A MILP plan of THREE for 3 si agents (first 1, second 2, third none), simulated (a
    short plan: the run is 5 k T = 100 steps)."""
    root = tmp_path_factory.mktemp("team")
    spec_path, plan_path = root / "three.stl", root / "plan.json"
    csv_path, mcap_path = root / "run.csv", root / "run.mcap"
    spec_path.write_text(THREE)
    planned = invoke("plan", spec_path, "--env", "si", "--n", 3, "--planner", "milp", "--team",
                     "first=1,second=2", "--time-limit", 2, "-o", plan_path)
    assert planned.exit_code == 0, planned.output
    simulated = invoke("simulate", plan_path, "--controller", "nominal", "--json", "--csv",
                       csv_path, "--mcap", mcap_path)
    assert simulated.exit_code == 0, simulated.output
    return plan_path, json.loads(simulated.stdout), csv_path, mcap_path


def test_a_team_plan_names_each_agents_spec_and_scores_it_on_its_own(team_run):
    plan_path, _, _, _ = team_run
    plan = read_plan(plan_path)
    assert plan.agent_specs == ("first", "second", "second")
    spec = plan_spec(plan)
    for agent, name in enumerate(plan.agent_specs):
        own = float(compile_spec(spec.member(name)).robustness(plan.waypoints[agent]))
        assert plan.plan_robustness[agent] == pytest.approx(own, abs=1e-5)
        assert own > 0  # the MILP planned each agent for its own spec
    other = float(compile_spec(spec.member("first")).robustness(plan.waypoints[1]))
    assert other < 0  # the second crew's plan (hold B) does not visit A


def test_simulate_reports_each_subteam_and_writes_each_agents_spec(team_run):
    _, result, csv_path, mcap_path = team_run
    assert list(result["subteams"]) == ["all", "first", "second"]
    assert [result["subteams"][name]["pairs"] for name in ("all", "first", "second")] == [
        3, 1, 2]
    agents = result["agents"]
    assert [agent["spec"] for agent in agents] == ["first", "second", "second"]
    second = [agent["success"] for agent in agents if agent["spec"] == "second"]
    assert result["subteams"]["second"]["success_rate"] == pytest.approx(np.mean(second))
    assert result["success_rate"] == pytest.approx(np.mean([a["success"] for a in agents]))
    with open(csv_path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert {(row["agent"], row["spec"]) for row in rows} == {
        ("0", "first"), ("1", "second"), ("2", "second")}
    log = read_run_mcap(mcap_path)
    assert log.agent_specs == ("first", "second", "second")
    assert log.metadata["agent_specs"] == "first,second,second"


def test_a_plan_whose_agent_specs_do_not_fit_its_spec_is_refused(team_run):
    plan_path, _, _, _ = team_run
    data = json.loads(plan_path.read_text())
    data["agent_specs"] = ["first", "second", "patrol"]
    with pytest.raises(PlanError, match="name 'patrol'"):
        plan_spec(plan_from_dict(data))
    del data["agent_specs"]
    with pytest.raises(PlanError, match="no agent_specs"):
        plan_spec(plan_from_dict(data))
    data["agent_specs"] = ["first"]
    with pytest.raises(PlanError, match="a list of 3 spec names"):
        plan_from_dict(data)


def test_eval_writes_a_row_per_episode_for_all_and_each_subteam(tmp_path):
    spec_path = tmp_path / "three.stl"
    spec_path.write_text(THREE)
    out = tmp_path / "run"
    args = ["eval", "--env", "si", "--spec", spec_path, "--n", 3, "--seeds", 2, "--planner",
            "milp", "--controller", "nominal", "--time-limit", 1, "--out", out, "--no-plots"]
    result = invoke(*args)
    assert result.exit_code == 0, result.output
    rows = read_episodes(out / "episodes.csv")
    subteams_written = ["all", "first", "second", "third"]
    assert [(row.seed, row.subteam) for row in rows] == [
        (seed, name) for seed in (0, 1) for name in subteams_written]
    assert {row.team for row in rows} == {"first=1,second=1,third=1"}
    for seed in (0, 1):
        by = {row.subteam: row for row in rows if row.seed == seed}
        # one agent per spec: the whole team's rates are the mean of its sub-teams'
        for metric in ("finish_rate", "safety_rate", "success_rate", "plan_satisfied_rate"):
            assert getattr(by["all"], metric) == pytest.approx(np.mean(
                [getattr(by[name], metric) for name in ("first", "second", "third")]))
        assert len({by[name].planning_time_s for name in subteams_written}) == 1
    with open(out / "summary.csv", newline="") as handle:
        summary = list(csv.DictReader(handle))
    assert [row["subteam"] for row in summary] == subteams_written
    assert "subteam" in result.stdout
    again = invoke(*args, "--resume", "--team", "first=2,second=1")
    assert again.exit_code == 2 and "team=first=1,second=1,third=1" in again.stderr


def test_a_team_file_needs_a_planner_trained_for_it():
    result = invoke("plan", CREWS, "--env", "si", "--n", 2)
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "mastl train" in result.stderr


def test_a_team_planner_is_told_each_agents_spec():
    from mastl_cli.envs import get_env
    from mastl_cli.nn.gnn import GnnConfig
    from mastl_cli.planning.episodes import planning_episode, planning_params
    from mastl_cli.planning.planner import PlannerConfig, init_planner, plan_waypoints

    env = get_env("si")
    params = planning_params(env)
    config = PlannerConfig(gnn=GnnConfig(width=8, layers=1), step_scale=2.5,
                           spec_names=("first", "second"))
    weights = init_planner(jax.random.PRNGKey(0), env, config)
    state = planning_episode(env, params, 3, seed=0)
    plan = jax.jit(lambda ids: plan_waypoints(weights, state, env, params, config, 4, ids))
    one, other = plan(jnp.asarray([0, 0, 1])), plan(jnp.asarray([0, 1, 1]))
    np.testing.assert_array_equal(one[2], other[2])  # same spec, same plan
    assert float(jnp.abs(one[1] - other[1]).max()) > 1e-6  # its spec changes agent 1's plan
    with pytest.raises(Exception, match="give each agent's spec"):
        plan_waypoints(weights, state, env, params, config, 4)


def test_a_team_planner_trains_on_random_mixes_and_plans_any_composition(tmp_path):
    from mastl_cli.control import get_controller
    from mastl_cli.envs import get_env
    from mastl_cli.planning.planner import PlannerConfig
    from mastl_cli.planning.train_planner import PlannerTrainConfig, make_train

    team = parse_spec(THREE, "three.stl")
    env = get_env("si")
    controller, controller_weights = get_controller("nominal", env)
    planner = PlannerConfig(kind="ode", step_scale=2.5, spec_names=team.names)
    config = PlannerTrainConfig(n_agents=3, batch_size=4, steps=5, learning_rate=1e-2,
                                final_learning_rate=1e-2, validate_every=1,
                                validation_episodes=2)
    trainer = make_train(env, team, planner, config, controller, controller_weights)
    state = trainer.init()
    for _ in range(5):
        state, metrics = trainer.iterate(state)
    assert all(bool(jnp.isfinite(value)) for value in metrics.values())
    assert 0.0 <= float(metrics["held_out_satisfied"]) <= 1.0
    with pytest.raises(Exception, match="is for the named specs"):
        make_train(env, team, PlannerConfig(kind="ode"), config, controller,
                   controller_weights)
    # its checkpoint plans any composition, each agent scored on its own spec
    spec_path, out = tmp_path / "three.stl", tmp_path / "ode"
    spec_path.write_text(THREE)
    _untrained_planner(out, load_spec(spec_path))
    for composition in ("first=2,second=1", "third=3"):
        planned = invoke("plan", spec_path, "--env", "si", "--n", 3, "--planner", "ode",
                         "--checkpoint", out, "--team", composition, "--refine", 0)
        assert planned.exit_code == 0, planned.output
        plan = plan_from_dict(json.loads(planned.stdout))
        assert plan.agent_specs == agent_specs(team, 3, composition)
        own = [float(compile_spec(team.member(name)).robustness(plan.waypoints[i]))
               for i, name in enumerate(plan.agent_specs)]
        np.testing.assert_allclose(plan.plan_robustness, own, atol=1e-5)


def _untrained_planner(directory: Path, spec, kind: str = "ode") -> None:
    """A planner checkpoint of fresh weights for `spec` (a member, or a team file), written
    as mastl train writes one: the planning tests need its files, not its training."""
    from mastl_cli.envs import get_env
    from mastl_cli.io.checkpoint import save_checkpoint
    from mastl_cli.planning.checkpoints import KIND, network_metadata, spec_metadata
    from mastl_cli.planning.planner import PlannerConfig, init_planner

    config = PlannerConfig(kind=kind, step_scale=2.5, spec_names=spec.names)
    weights = init_planner(jax.random.PRNGKey(0), get_env("si"), config)
    save_checkpoint(directory, weights, {"kind": KIND, "env": "si",
                                         "spec": spec_metadata(spec),
                                         "network": network_metadata(config)})


def test_separate_planners_each_plan_their_own_spec_for_their_own_agents(tmp_path):
    spec_path, root = tmp_path / "three.stl", tmp_path / "planners"
    spec_path.write_text(THREE)
    team = load_spec(spec_path)
    (root / "three" / "si").mkdir(parents=True)
    _untrained_planner(root / "three" / "si" / "ode-second", team.member("second"))
    planned = invoke("plan", spec_path, "--env", "si", "--n", 2, "--planner", "ode", "--team",
                     "second=2", "--separate-planners", "--planner-root", root, "--refine", 0)
    assert planned.exit_code == 0, planned.output
    plan = plan_from_dict(json.loads(planned.stdout))
    assert plan.agent_specs == ("second", "second")
    # a spec without its own planner is one sentence naming the command that trains it
    alone = invoke("plan", spec_path, "--env", "si", "--n", 2, "--planner", "ode", "--team",
                   "first=2", "--separate-planners", "--planner-root", root)
    assert alone.exit_code == 2 and "--spec-name first" in alone.stderr
    wrong = invoke("plan", spec_path, "--env", "si", "--n", 2, "--planner", "ode",
                   "--checkpoint", root / "three" / "si" / "ode-second")
    assert wrong.exit_code == 2 and "its spec second" in wrong.stderr
    unknown = invoke("train", spec_path, "--spec-name", "fourth", "--env", "si")
    assert unknown.exit_code == 2 and "no spec named 'fourth'" in unknown.stderr
