"""CE, the centralized counterexample-guided planner (mastl_cli.planning.ce)."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.dsl import parse_spec
from mastl_cli.envs import get_env
from mastl_cli.errors import MastlError
from mastl_cli.planning.ce import (
    CeConfig,
    ce_status,
    executed_robustness,
    worst_start_offsets,
)
from mastl_cli.planning.episodes import planning_episode, planning_episodes, planning_params
from mastl_cli.planning.evaluate import ce_planner, plan_cell
from mastl_cli.stl import compile_spec
from tests.conftest import TINY_SPEC, invoke

RADIUS = CeConfig().goal_radius


@pytest.fixture(scope="module")
def tiny():
    spec = parse_spec(TINY_SPEC, "tiny.stl")
    env = get_env("si")
    return spec, compile_spec(spec), env, planning_params(env)


@pytest.fixture(scope="module")
def tiny_plans(tiny):
    """The default CE of two episodes (N = 3, seeds 0 and 1), planned as `mastl eval` does."""
    spec, _, env, params = tiny
    planner = ce_planner(spec)
    starts = [planning_episode(env, params, 3, seed) for seed in (0, 1)]
    return starts, [planner(start) for start in starts], planner


def test_plans_satisfy_the_spec_from_every_start_in_the_range(tiny, tiny_plans):
    _, compiled, _, _ = tiny
    starts, plans, planner = tiny_plans
    for start, plan in zip(starts, plans):
        assert plan.waypoints.shape == (3, 5, 2)
        assert bool(jnp.all(compiled.robustness(plan.waypoints) > 0))
        assert bool(jnp.all(plan.worst_robustness >= 0)) and ce_status(plan) == ("ok",) * 3
        # robust after the first round, so no counterexample round follows
        assert int(plan.rounds) == 1
        # starts the adversary never saw: the followed plan satisfies the spec from each
        range_ = CeConfig().start_range
        offsets = jax.random.uniform(jax.random.PRNGKey(9), (200, 3, 2), minval=-range_,
                                     maxval=range_)
        sampled = jax.jit(jax.vmap(lambda o, w, p: executed_robustness(
            compiled, w, p + o, RADIUS, None), (0, None, None)))(
                offsets, plan.waypoints, start.agents[:, :2])
        assert float(jnp.min(sampled)) >= 0
    np.testing.assert_array_equal(planner(starts[0]).waypoints, plans[0].waypoints)


def test_adversary_reaches_the_worst_start_of_a_grid(tiny):
    """A plan whose first waypoint sits near A's edge: how the follower enters its radius,
    hence the robustness, depends on where it starts. The adversary's offsets must be as bad
    as the worst of a 41 x 41 grid of offsets in the box."""
    _, compiled, _, _ = tiny
    starts = jnp.array([[1.2, -0.9], [-1.0, 0.3]])
    waypoints = jnp.broadcast_to(jnp.array([[0.1, 0.05]] * 3 + [[2.0, 2.1]] * 2), (2, 5, 2))
    config = CeConfig(start_range=0.5, attack_steps=60, attack_learning_rate=0.03)
    found = jax.jit(lambda key: worst_start_offsets(compiled, starts, waypoints, config, key))(
        jax.random.PRNGKey(1))
    exact = jax.jit(lambda offsets: executed_robustness(compiled, waypoints, starts + offsets,
                                                        RADIUS, None))
    grid = jnp.linspace(-0.5, 0.5, 41)
    offsets = jnp.stack(jnp.meshgrid(grid, grid), -1).reshape(-1, 1, 2)
    on_grid = jax.vmap(lambda o: exact(jnp.broadcast_to(o, (2, 2))))(offsets)  # [G, 2]
    worst = jnp.min(on_grid, axis=0)
    assert bool(jnp.all(jnp.max(on_grid, axis=0) - worst > 0.02))  # the start matters
    np.testing.assert_array_less(exact(found), worst + 0.01)


def test_eval_cells_and_plan_run_ce(tiny, tiny_plans, tmp_path):
    spec, _, env, params = tiny
    cell = plan_cell(spec, env, params, "ce", planning_episodes(env, params, 3, [0, 1]))
    np.testing.assert_allclose(cell.waypoints, np.stack([p.waypoints for p in tiny_plans[1]]),
                               atol=1e-6)
    assert cell.agent_status == (("ok",) * 3,) * 2 and min(cell.planning_time_s) > 0
    # a spec no plan satisfies: every round runs, and the JSON says so agent by agent
    unsatisfiable = tmp_path / "apart.stl"
    unsatisfiable.write_text("plan length = 4, interval = 5\n"
                             "region A = box(center=(0, 0), size=0.5)\n"
                             "region B = box(center=(3, 0), size=0.5)\n"
                             "spec = in(A) and in(B)\n")
    result = invoke("plan", unsatisfiable, "--env", "si", "--n", "3", "--planner", "ce")
    assert result.exit_code == 0, result.output
    plan = json.loads(result.stdout)
    assert plan["planner"] == "ce" and plan["refine"] == 0 and plan["planning_time_s"] > 0
    assert plan["agent_status"] == ["counterexample"] * 3 and max(plan["plan_robustness"]) < 0
    refused = invoke("plan", unsatisfiable, "--env", "si", "--n", "3", "--planner", "ce",
                     "--refine", "5")
    assert refused.exit_code == 2 and "learned planners, not ce" in refused.output


def test_bad_settings_are_refused():
    with pytest.raises(MastlError, match="plan_steps >= 1"):
        CeConfig(plan_steps=0)
    with pytest.raises(MastlError, match="learning rates"):
        CeConfig(learning_rate=0.0)
