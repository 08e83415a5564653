"""The learned planners: shapes for any N, finite gradients, training lowers the loss."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.control import get_controller
from mastl_cli.dsl import parse_spec
from mastl_cli.envs import EnvState, Obstacles, get_env
from mastl_cli.errors import MastlError
from mastl_cli.nn.gnn import GnnConfig
from mastl_cli.planning.episodes import planning_episode, planning_episodes, planning_params
from mastl_cli.planning.losses import (
    LossContext,
    achievability,
    crowding,
    entry_points,
    length_term,
    obstacle_term,
    parking,
    path_clearance,
    path_lengths,
    path_points,
    plan_overshoot,
    planner_loss,
    realized_times,
    separation,
    separation_term,
    trace_robustness,
    workspace_bounds,
    workspace_term,
)
from mastl_cli.planning.planner import PlannerConfig, init_planner, plan_waypoints
from mastl_cli.planning.train_planner import PlannerTrainConfig, make_train
from mastl_cli.sim import FollowConfig, simulate
from mastl_cli.stl import compile_spec
from tests.conftest import TINY_SPEC

TINY = GnnConfig(width=8, layers=2)


@pytest.fixture(scope="module")
def spec():
    return parse_spec(TINY_SPEC, "tiny.stl")


@pytest.mark.parametrize("kind", ["gnn-ode", "ode"])
@pytest.mark.parametrize("env_name", ["si", "dubins"])
@pytest.mark.slow
def test_plan_shapes_for_any_number_of_agents(kind, env_name):
    env = get_env(env_name)
    params = planning_params(env)
    config = PlannerConfig(kind=kind, gnn=TINY)
    weights = init_planner(jax.random.PRNGKey(0), env, config)
    # jitted as the CLI calls it: one compilation per agent count, not one per eager op
    plan_fn = jax.jit(plan_waypoints, static_argnums=(2, 3, 4, 5))
    for n_agents in (1, 8, 33):
        state = planning_episode(env, params, n_agents, seed=3)
        plan = plan_fn(weights, state, env, params, config, 6)
        assert plan.shape == (n_agents, 7, 2) and bool(jnp.all(jnp.isfinite(plan)))
    if kind == "ode":  # the ablation starts where the agent is
        np.testing.assert_array_equal(plan[:, 0], state.agents[:, :2])


def test_ode_steps_follow_the_recurrence():
    env = get_env("si")
    params = planning_params(env)
    config = PlannerConfig(kind="ode")
    weights = init_planner(jax.random.PRNGKey(1), env, config)
    # make the steps large enough to see: the fresh init keeps them near zero
    weights = jax.tree.map(lambda x: x * 30.0, weights)
    state = planning_episode(env, params, 3, seed=0)
    plan = plan_waypoints(weights, state, env, params, config, length=3)
    from mastl_cli.nn.mlp import apply_mlp
    for t in range(3):
        inputs = jnp.concatenate([plan[:, t], jnp.full((3, 1), t / 3)], axis=-1)
        delta = jnp.tanh(apply_mlp(weights["ode"], inputs, activate_last=False))
        expected = plan[:, t] + config.step_scale * delta
        np.testing.assert_allclose(plan[:, t + 1], expected, rtol=1e-5, atol=1e-5)
    assert float(jnp.max(jnp.abs(plan[:, 1:] - plan[:, :-1]))) > 0.1


@pytest.mark.slow
def test_gnn_ode_plans_depend_on_the_neighbours():
    env = get_env("si")
    params = planning_params(env)
    config = PlannerConfig(kind="gnn-ode", gnn=TINY)
    weights = init_planner(jax.random.PRNGKey(2), env, config)
    weights["head"] = jax.tree.map(lambda x: x * 30.0, weights["head"])
    state = planning_episode(env, params, 2, seed=0)
    close = state._replace(agents=jnp.array([[1.0, 1.0], [1.2, 1.0]]))
    far = state._replace(agents=jnp.array([[1.0, 1.0], [3.5, 3.5]]))
    alone = plan_waypoints(weights, far, env, params, config, 4)[0]
    together = plan_waypoints(weights, close, env, params, config, 4)[0]
    assert float(jnp.max(jnp.abs(alone - together))) > 1e-4


def test_the_planning_graph_radius_sets_which_agents_a_plan_depends_on():
    env = get_env("si")
    params = planning_params(env)
    state = planning_episode(env, params, 2, seed=0)
    other_at = lambda x: state._replace(agents=jnp.array([[1.0, 1.0], [x, 1.0]]))

    def first_plan(config, x):
        weights = init_planner(jax.random.PRNGKey(2), env, config)
        weights["head"] = jax.tree.map(lambda w: w * 30.0, weights["head"])
        return plan_waypoints(weights, other_at(x), env, params, config, 4)[0]

    sensing = PlannerConfig(kind="gnn-ode", gnn=TINY)  # R = 0.5 m
    wide = dataclasses.replace(sensing, graph_radius=2.0)
    moved = lambda config: float(jnp.max(jnp.abs(first_plan(config, 2.5)
                                                 - first_plan(config, 2.6))))
    assert moved(sensing) == 0.0  # 1.5 m away: outside R
    assert moved(wide) > 1e-4
    assert float(jnp.max(jnp.abs(first_plan(wide, 3.2) - first_plan(wide, 3.3)))) == 0.0
    with pytest.raises(MastlError, match="radius"):
        PlannerConfig(graph_radius=0.0)


def test_separation_counts_close_pairs_once():
    plan = jnp.array([[[0.0, 0.0]], [[0.3, 0.0]], [[5.0, 5.0]]])  # 3 agents, T = 0
    # one pair at 0.3 < 0.4: (0.1)^2, averaged over 3 agents and 1 time
    np.testing.assert_allclose(separation(plan, 0.4), 0.01 / 3, rtol=1e-4)
    assert float(separation(plan, 0.2)) == 0.0


@pytest.mark.parametrize("window", [0, 2, 9])
def test_separation_window_matches_a_loop_over_agent_pairs_and_times(window):
    rng = np.random.default_rng(3)
    plan = rng.uniform(0.0, 1.0, (4, 6, 2))
    expected = 0.0
    for i in range(4):
        for j in range(4):
            for t in range(6):
                for u in range(6):
                    if i != j and abs(t - u) <= window:
                        gap = np.linalg.norm(plan[i, t] - plan[j, u])
                        expected += max(0.6 - gap, 0.0) ** 2
    np.testing.assert_allclose(separation(jnp.asarray(plan), 0.6, window),
                               expected / (2 * 4 * 6), rtol=1e-5)


def test_separation_samples_count_the_paths_between_waypoints_at_equal_times():
    """Two agents that swap sides of a 4 m square meet midway between their waypoints: the
    waypoints alone are always 4 m apart, the driven paths cross at (0, 0) at the same time."""
    start = jnp.asarray([[[-2.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]]], jnp.float32)
    plans = jnp.asarray([[[[-2.0, 0.0], [2.0, 0.0]], [[2.0, 0.0], [-2.0, 0.0]]]], jnp.float32)
    starts = EnvState(agents=start, goals=start[..., :2],
                      obstacles=Obstacles(jnp.zeros((1, 0, 2)), jnp.zeros((1, 0, 2)),
                                          jnp.zeros((1, 0))))
    waypoints_only = PlannerTrainConfig(separation_distance=0.5)
    assert float(separation_term(plans, starts, None, waypoints_only)) == 0.0
    sampled = dataclasses.replace(waypoints_only, separation_samples=4)
    points = np.asarray(path_points(start[0, :, :2], plans[0], 4))  # [2, 8, 2]
    gap = lambda d: np.sqrt(np.sum(d**2) + 1e-8)  # the term's norm, smooth at 0
    expected = sum(max(0.5 - gap(points[i, t] - points[1 - i, t]), 0.0) ** 2
                   for i in range(2) for t in range(8)) / (2 * 2 * 8)
    assert expected > 0  # the midpoints coincide
    np.testing.assert_allclose(float(separation_term(plans, starts, None, sampled)), expected,
                               rtol=1e-5)
    with pytest.raises(MastlError, match="separation_samples"):
        PlannerTrainConfig(separation_samples=-1)


def test_realized_times_keep_reach_steps_and_extrapolate_the_rest_by_the_interval():
    reach = jnp.asarray([[12, 30, -1, -1], [-1, -1, -1, -1], [5, -1, 40, -1]], jnp.int32)
    np.testing.assert_array_equal(realized_times(reach, 10),
                                  [[12, 30, 40, 50], [10, 20, 30, 40], [5, 15, 40, 50]])
    batched = realized_times(jnp.stack([reach, reach[::-1]]), 10)  # any leading axes
    np.testing.assert_array_equal(batched[1], realized_times(reach[::-1], 10))


@pytest.mark.parametrize("window", [0.0, 15.0, 1e9])
def test_crowding_matches_a_loop_over_waypoint_pairs_reached_close_in_time(window):
    rng = np.random.default_rng(5)
    plan = rng.uniform(0.0, 1.0, (4, 5, 2))
    times = rng.integers(0, 60, (4, 5)).astype(np.float32)
    times[1, 2] = times[0, 3]  # an exact tie counts at window 0
    expected = 0.0
    for i in range(4):
        for j in range(4):
            for t in range(5):
                for u in range(5):
                    if i != j and abs(times[i, t] - times[j, u]) <= window:
                        gap = np.linalg.norm(plan[i, t] - plan[j, u])
                        expected += max(0.7 - gap, 0.0) ** 2
    value = crowding(jnp.asarray(plan), jnp.asarray(times), 0.7, window)
    np.testing.assert_allclose(value, expected / (2 * 4 * 5), rtol=1e-5)
    assert expected > 0
    # its gradient moves waypoints only: finite, and zero for a waypoint nobody is near
    far = jnp.asarray(plan).at[2, 4].set(jnp.asarray([50.0, 50.0]))
    grad = jax.grad(lambda p: crowding(p, jnp.asarray(times), 0.7, window))(far)
    assert bool(jnp.all(jnp.isfinite(grad))) and float(jnp.abs(grad[2, 4]).max()) == 0.0


def _walked_entry_points(start, waypoints, radius, stride=1e-4):
    """Brute force: walk in tiny strides toward each waypoint until within the radius."""
    position, entries = np.array(start, float), []
    for waypoint in waypoints:
        while np.linalg.norm(position - waypoint) >= radius:
            heading = waypoint - position
            position = position + stride * heading / np.linalg.norm(heading)
        entries.append(position.copy())
    return np.array(entries)


def test_entry_points_match_a_walked_straight_line():
    rng = np.random.default_rng(4)
    starts = rng.uniform(-2, 2, (5, 2))
    waypoints = rng.uniform(-2, 2, (5, 6, 2))
    waypoints[:, 3] = waypoints[:, 2] + 0.1  # within the radius of the last entry point
    entries = entry_points(jnp.asarray(starts), jnp.asarray(waypoints), 0.3)
    for agent in range(5):
        np.testing.assert_allclose(entries[agent], _walked_entry_points(
            starts[agent], waypoints[agent], 0.3), atol=1e-3)


def test_entry_points_gradient_matches_finite_differences(x64):
    # the gradient is written out by hand (a custom VJP), so check it, jitted and vmapped
    # over agents, against central differences, with one waypoint of each agent reached
    # where the agent already stands (the projection's other branch)
    rng = np.random.default_rng(5)
    starts = rng.uniform(-2, 2, (4, 2))
    waypoints = rng.uniform(-2, 2, (4, 6, 2))
    entries = np.asarray(entry_points(jnp.asarray(starts), jnp.asarray(waypoints), 0.3))
    heading = rng.normal(size=(4, 2))
    waypoints[:, 3] = entries[:, 2] + 0.1 * heading / np.linalg.norm(heading, axis=-1,
                                                                      keepdims=True)
    cotangent = rng.normal(size=(6, 2))

    def loss(start, plan):
        return jnp.sum(cotangent * entry_points(start, plan, 0.3))

    start_grads, plan_grads = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1))))(
        jnp.asarray(starts), jnp.asarray(waypoints))
    assert float(jnp.abs(plan_grads[:, 3]).max()) == 0.0  # reached without moving
    value = jax.jit(loss)
    step = 1e-6
    for agent in range(4):
        for array, grads in ((starts, start_grads), (waypoints, plan_grads)):
            numeric = np.zeros(array.shape[1:])
            for index in np.ndindex(*array.shape[1:]):
                moved = [starts[agent].copy(), waypoints[agent].copy()]
                which = 0 if array is starts else 1
                moved[which][index] += step
                up = float(value(*moved))
                moved[which][index] -= 2 * step
                numeric[index] = (up - float(value(*moved))) / (2 * step)
            np.testing.assert_allclose(grads[agent], numeric, atol=1e-6)


def test_entry_points_are_where_the_closed_loop_records_late_reaches():
    # a single integrator under u_ref heads straight for its waypoint; with interval 1 it is
    # always late, so each reach is recorded where it first comes within r_goal
    env = get_env("si")
    params = planning_params(env)
    controller, weights = get_controller("nominal", env)
    state = planning_episode(env, params, 1, seed=2)
    start = state.agents[:, :2]
    waypoints = start[:, None] + jnp.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.2], [0.1, 1.3]])
    rollout = simulate(env, params, jax.tree.map(lambda a: a[None], state), waypoints[None],
                       1, controller, weights, FollowConfig(horizon_factor=400))
    assert bool(jnp.all(rollout.final.reach_step >= 0))
    # within one step of travel (u_ref's speed is at most 1.38 * 0.5 m/s, dt 0.03 s)
    np.testing.assert_allclose(rollout.final.reach_position[0, 0],
                               entry_points(start, waypoints, 0.3)[0], atol=0.025)


def test_reach_trace_robustness_is_the_smaller_of_plan_and_entries(spec):
    compiled = compile_spec(spec)
    rng = np.random.default_rng(0)
    waypoints = jnp.asarray(rng.uniform(-1, 3, (3, 4, 5, 2)))
    starts = jnp.asarray(rng.uniform(-1, 3, (3, 4, 2)))
    plan = trace_robustness(compiled, waypoints, starts, "plan", 0.3, 20.0, "logsumexp")
    reach = trace_robustness(compiled, waypoints, starts, "reach", 0.3, 20.0, "logsumexp")
    entries = entry_points(starts, waypoints, 0.3)
    np.testing.assert_allclose(reach, jnp.minimum(
        plan, compiled.robustness(entries, 20.0, "logsumexp")), rtol=1e-6)
    assert plan.shape == (3, 4) and bool(jnp.any(reach < plan))


def test_plan_target_adds_the_plans_own_robustness_up_to_its_hinge(spec):
    env = get_env("si")
    params = planning_params(env)
    controller, controller_weights = get_controller("nominal", env)
    compiled = compile_spec(spec)
    starts = planning_episodes(env, params, 4, [0, 1, 2])
    rng = np.random.default_rng(2)
    waypoints = rng.uniform(-1, 3, (3, 4, 5, 2))
    # half the agents hold plans through the middles of A, then B (robustness up to 0.5)
    waypoints[:, :2] = np.array([[0, 0]] * 3 + [[2, 2]] * 2) + rng.normal(0, 0.15, (3, 2, 5, 2))
    waypoints = jnp.asarray(waypoints, jnp.float32)
    context = LossContext(compiled, env, params, controller, controller_weights, 5,
                          workspace_bounds(spec, 4.0))
    common = PlannerTrainConfig(achievability="none", lambda_stl=2.0, lambda_ach=0.0,
                                lambda_sep=0.0, robustness_target=0.15,
                                robustness_trace="reach")
    without = planner_loss(waypoints, starts, context, common)
    with_plan = planner_loss(waypoints, starts, context,
                             dataclasses.replace(common, plan_robustness_target=0.2))
    plan = np.asarray(compiled.robustness(waypoints, 20.0, "logsumexp"))
    assert (plan > 0.2).any() and (plan < 0.2).any()  # both sides of the hinge are exercised
    np.testing.assert_allclose(float(with_plan.total), float(without.total)
                               - 2.0 * np.minimum(plan, 0.2).mean(), rtol=1e-5)
    np.testing.assert_allclose(float(with_plan.terms["stl"]), float(without.terms["stl"]))
    assert "plan_stl" in with_plan.terms and "achievability" not in with_plan.terms


def test_workspace_holds_the_area_and_every_region_and_counts_squared_overshoot(spec):
    # TINY_SPEC's region A is the box of side 1 centred at (0, 0): it reaches -0.5
    assert workspace_bounds(spec, 4.0) == ((-0.5, -0.5), (4.0, 4.0))
    context = LossContext(None, None, None, None, None, 5, ((-0.5, -0.5), (4.0, 4.0)))
    plans = jnp.asarray([[[[0.0, 0.0], [5.0, 1.0], [-1.5, 4.5]]]])  # [B=1, N=1, 3, 2]
    expected = (0.0 + 1.0**2 + (1.0**2 + 0.5**2)) / 3  # per waypoint, summed over axes
    np.testing.assert_allclose(float(workspace_term(plans, None, context, None)), expected,
                               rtol=1e-6)


def test_workspace_inset_pulls_only_the_sides_that_reach_the_outside_edge():
    # outside counts beyond the 4 m area grown by 0.5 m: [-0.5, 4.5]
    along_edge = parse_spec("const T = 3\nplan length = T, interval = 5\n"
                            "region A = box(center=(0, 0), size=1.0)\n"
                            "region F = ball(center=(6, 2), radius=0.5)\n"
                            "spec = eventually[0, T] in(A) and eventually[0, T] in(F)\n",
                            "edge.stl")
    # A reaches the edge at x = y = -0.5 and is pulled in; F lies beyond x = 4.5 and keeps
    # its side; the top side (the area's own 4.0) is already 0.5 inside the edge
    assert workspace_bounds(along_edge, 4.0, 0.2) == ((-0.3, -0.3), (6.5, 4.0))
    np.testing.assert_allclose(workspace_bounds(along_edge, 4.0, 0.7), ((0.2, 0.2), (6.5, 3.8)))
    assert workspace_bounds(along_edge, 4.0) == ((-0.5, -0.5), (6.5, 4.0))


def test_length_is_the_driven_path_from_the_start_through_every_waypoint():
    rng = np.random.default_rng(4)
    plans = rng.uniform(0, 4, (2, 3, 5, 2))
    starts = planning_episodes(get_env("si"), planning_params(get_env("si")), 3, [0, 1])
    path = np.concatenate([np.asarray(starts.agents)[:, :, None, :2], plans], axis=2)
    expected = np.mean([sum(np.linalg.norm(path[b, i, t + 1] - path[b, i, t])
                            for t in range(5)) for b in range(2) for i in range(3)])
    np.testing.assert_allclose(float(length_term(jnp.asarray(plans, jnp.float32), starts, None,
                                                 None)), expected, rtol=1e-5)


def _box_distance(point, center, half):
    """Signed distance of a point to an axis-aligned box, by its definition."""
    excess = np.abs(np.asarray(point) - center) - half
    outside = np.linalg.norm(np.maximum(excess, 0.0))
    return outside if outside > 0 else float(np.max(excess))


def _one_agent_episode(start, obstacles):
    agents = jnp.asarray([[[*start, 0.0, 0.0]]], jnp.float32)  # [B=1, N=1, 4]
    return EnvState(agents=agents, goals=agents[..., :2],
                    obstacles=jax.tree.map(lambda a: a[None], obstacles))


def test_obstacle_term_sums_squared_intrusion_of_the_driven_path_into_the_clearance():
    start, plan = np.array([0.0, 0.0]), np.array([[2.0, 0.1], [2.0, 1.2], [0.5, 1.2]])
    center, half = np.array([1.0, 0.0]), np.array([0.3, 0.15])
    # the same rectangle twice: axis-aligned, and turned a quarter with its sides swapped
    obstacles = Obstacles(jnp.asarray([center, center], jnp.float32),
                          jnp.asarray([half, half[::-1]], jnp.float32),
                          jnp.asarray([0.0, np.pi / 2], jnp.float32))
    points = np.asarray(path_points(jnp.asarray(start), jnp.asarray(plan, jnp.float32)))
    path = np.concatenate([start[None], plan])
    walked = [path[t] + f / 4 * (path[t + 1] - path[t]) for t in range(3) for f in (1, 2, 3, 4)]
    np.testing.assert_allclose(points, walked, atol=1e-6)
    config = PlannerTrainConfig(obstacle_clearance=0.25)
    expected = 2 * sum(max(0.25 - _box_distance(p, center, half), 0.0) ** 2 for p in walked)
    starts = _one_agent_episode(start, obstacles)
    plans = jnp.asarray(plan[None, None], jnp.float32)
    np.testing.assert_allclose(float(obstacle_term(plans, starts, None, config)), expected,
                               rtol=1e-5)
    clearance = min(_box_distance(p, center, half) for p in walked)
    np.testing.assert_allclose(float(path_clearance(starts.agents[0, :, :2], plans[0],
                                                    jax.tree.map(lambda a: a[0],
                                                                 starts.obstacles))[0]),
                               clearance, atol=1e-6)
    assert clearance < 0  # the first segment crosses the rectangle
    nothing = Obstacles(jnp.zeros((0, 2)), jnp.zeros((0, 2)), jnp.zeros((0,)))
    assert float(obstacle_term(plans, _one_agent_episode(start, nothing), None, config)) == 0.0


def test_parking_counts_the_last_waypoint_against_every_waypoint_of_the_others():
    rng = np.random.default_rng(1)
    plan = rng.uniform(0, 1.5, (4, 3, 2))
    expected = 0.0
    for i in range(4):  # brute force over (i, j != i, t)
        for j in range(4):
            for t in range(3):
                gap = np.linalg.norm(plan[i, -1] - plan[j, t])
                expected += (i != j) * max(0.6 - gap, 0.0) ** 2
    np.testing.assert_allclose(parking(jnp.asarray(plan), 0.6), expected / 12, rtol=1e-4)
    # an agent's own earlier waypoints never count
    alone = jnp.asarray(rng.uniform(0, 0.1, (1, 5, 2)))
    assert float(parking(alone, 0.6)) == 0.0


@pytest.mark.parametrize("kind", ["paper", "code"])
def test_achievability_is_zero_for_a_plan_that_is_already_followed(kind):
    env = get_env("si")
    params = planning_params(env)
    controller, weights = get_controller("nominal", env)
    state = planning_episode(env, params, 3, seed=1)
    still = jnp.repeat(state.agents[:, None, :2], 4, axis=1)
    gaps = achievability(kind, env, params, controller, weights, state, still, interval=5)
    np.testing.assert_allclose(gaps, 0.0, atol=1e-3)
    moved = still.at[:, :, 0].add(1.0)  # 1 m away, further than 5 steps can go
    assert bool(jnp.all(achievability(kind, env, params, controller, weights, state, moved,
                                      interval=5) > 0.5))


@pytest.mark.parametrize("kind", ["paper", "code"])
@pytest.mark.slow
def test_loss_gradients_are_finite_and_match_finite_differences(spec, kind):
    env = get_env("dubins")
    params = planning_params(env)
    controller, controller_weights = get_controller("nominal", env)
    config = PlannerConfig(kind="gnn-ode", gnn=TINY)
    weights = init_planner(jax.random.PRNGKey(0), env, config)
    starts = planning_episodes(env, params, 4, [0, 1])
    compiled = compile_spec(spec)
    context = LossContext(compiled, env, params, controller, controller_weights, 5,
                          workspace_bounds(spec, 4.0))
    # every term on, the workspace and length ones included
    terms = PlannerTrainConfig(achievability=kind, temperature=3.0, operator="softmax",
                               lambda_sep=0.0, robustness_target=None, lambda_workspace=1.0,
                               lambda_length=0.1, parking_distance=0.3)

    def loss(weights):
        plans = jax.vmap(lambda s: plan_waypoints(weights, s, env, params, config, 4))(starts)
        return planner_loss(plans, starts, context, dataclasses.replace(
            terms, separation_distance=0.4, lambda_sep=1.0)).total

    grads = jax.jit(jax.grad(loss))(weights)
    leaves = jax.tree.leaves(grads)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in leaves)
    assert sum(float(jnp.sum(jnp.abs(g))) for g in leaves) > 0
    # directional derivative along a random direction, in float64
    with jax.enable_x64(True):
        weights64 = jax.tree.map(lambda x: x.astype(jnp.float64), weights)
        direction = jax.tree.map(lambda x: jax.random.normal(jax.random.PRNGKey(5), x.shape,
                                                             jnp.float64), weights64)
        starts64 = jax.tree.map(lambda x: x.astype(jnp.float64) if x.dtype == jnp.float32
                                else x, starts)

        def loss64(weights):
            plans = jax.vmap(lambda s: plan_waypoints(weights, s, env, params, config, 4))(
                starts64)
            return planner_loss(plans, starts64, context, terms).total

        # jitted as training jits it (this caught a miscompiled softmax gradient: bench/notes/
        # 2026-12-16-xla-softmax-gradient.md; the suite's XLA no longer optimises, so
        # test_stl_smooth checks that gradient under the optimising backend)
        grads64 = jax.jit(jax.grad(loss64))(weights64)
        analytic = sum(float(jnp.vdot(g, d)) for g, d in zip(jax.tree.leaves(grads64),
                                                             jax.tree.leaves(direction)))
        h = 1e-6
        shift = lambda s: jax.tree.map(lambda w, d: w + s * d, weights64, direction)
        loss64 = jax.jit(loss64)  # one compilation for both shifted points; values are exact
        numeric = (float(loss64(shift(h))) - float(loss64(shift(-h)))) / (2 * h)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-4, atol=1e-6)


@pytest.mark.slow
def test_a_few_training_steps_lower_the_loss(spec):
    env = get_env("si")
    controller, controller_weights = get_controller("nominal", env)
    config = PlannerTrainConfig(n_agents=3, batch_size=4, steps=30, learning_rate=1e-2,
                                final_learning_rate=1e-2, lambda_sep=1.0)
    trainer = make_train(env, spec, PlannerConfig(kind="gnn-ode", gnn=TINY),
                         config, controller, controller_weights)
    state = trainer.init()
    losses = []
    for _ in range(30):
        state, metrics = trainer.iterate(state)
        losses.append(float(metrics["loss"]))
    assert np.mean(losses[-5:]) < np.mean(losses[:5]) - 0.1
    assert float(metrics["robustness_exact"]) > -1.0


@pytest.mark.slow
def test_extra_agent_counts_add_their_loss_with_as_many_agents_in_all(spec):
    env = get_env("si")
    controller, controller_weights = get_controller("nominal", env)
    planner = PlannerConfig(kind="gnn-ode", gnn=TINY)
    config = PlannerTrainConfig(n_agents=3, also_n_agents=(6,), batch_size=4, steps=10,
                                separation_distance=1.0, parking_distance=0.5)
    compiled = compile_spec(spec)
    trainer = make_train(env, spec, planner, config, controller, controller_weights)
    state = trainer.init()
    metrics = trainer.iterate(state)[1]
    params = trainer.params

    @functools.partial(jax.jit, static_argnums=(1, 2))
    def reference(key, n_agents, n_episodes):
        starts = jax.vmap(lambda k: env.reset(k, params, n_agents))(
            jax.random.split(key, n_episodes))
        waypoints = jax.vmap(lambda s: plan_waypoints(state.weights, s, env, params, planner,
                                                      4))(starts)
        context = LossContext(compiled, env, params, controller, controller_weights, 5,
                              workspace_bounds(spec, config.area_size))
        return planner_loss(waypoints, starts, context, config)

    _, main_key, crowd_key = jax.random.split(state.key, 3)
    main, crowd = reference(main_key, 3, 4), reference(crowd_key, 6, 2)  # 12 agents each
    np.testing.assert_allclose(float(metrics["loss"]), (float(main.total)
                                                        + float(crowd.total)) / 2, rtol=1e-5)
    np.testing.assert_allclose(float(metrics["separation"]), float(main.terms["separation"]),
                               rtol=1e-5)
    assert abs(float(crowd.total) - float(main.total)) > 1e-3  # the two batches differ
    with pytest.raises(MastlError, match="agent count"):
        PlannerTrainConfig(also_n_agents=(0,))


@pytest.mark.slow
def test_crowding_rolls_out_crowd_episodes_and_scores_their_realized_times(spec):
    from mastl_cli.planning.train_planner import PlannerTrainState

    env = get_env("si")
    controller, controller_weights = get_controller("nominal", env)
    planner = PlannerConfig(kind="ode")
    config = PlannerTrainConfig(n_agents=3, batch_size=2, steps=10, lambda_crowd=5.0,
                                crowd_distance=2.0, crowd_agents=5, crowd_episodes=2,
                                crowd_every=3, crowd_horizon=1.0)
    trainer = make_train(env, spec, planner, config, controller, controller_weights)
    state = trainer.init()
    after_one, metrics = trainer.iterate(state)
    starts, times = after_one.crowd_starts, after_one.crowd_times
    assert starts.agents.shape[:2] == (2, 5) and times.shape == (2, 5, 5)
    # brute force: the same episodes planned by the weights of step 0 and followed by simulate
    waypoints = jax.vmap(lambda s: plan_waypoints(state.weights, s, env, trainer.params,
                                                  planner, 4))(starts)
    rollout = simulate(env, trainer.params, starts, waypoints, 5, controller,
                       controller_weights, FollowConfig(horizon_factor=1, chunk=21))
    reach = rollout.final.reach_step
    assert 0 < int(jnp.sum(reach < 0)) < reach.size  # some reached, some extrapolated
    np.testing.assert_array_equal(times, realized_times(reach, 5))
    expected = np.mean([float(crowding(waypoints[e], times[e], 2.0, 5.0)) for e in range(2)])
    np.testing.assert_allclose(float(metrics["crowding"]), expected, rtol=1e-5)
    without = make_train(env, spec, planner, dataclasses.replace(config, lambda_crowd=0.0),
                         controller, controller_weights)
    plain_state, plain = without.iterate(without.init())
    np.testing.assert_allclose(float(metrics["loss"]), float(plain["loss"]) + 5.0 * expected,
                               rtol=1e-5)
    assert plain_state.crowd_starts is None and float(plain["crowding"]) == 0.0
    # the episodes are kept until the next rollout (every 3 steps)
    after_two = trainer.iterate(after_one)[0]
    np.testing.assert_array_equal(after_two.crowd_starts.agents, starts.agents)
    after_four = trainer.iterate(trainer.iterate(after_two)[0])[0]
    assert not np.array_equal(after_four.crowd_starts.agents, starts.agents)
    assert isinstance(after_four, PlannerTrainState)
    # with a ramp, no rollout while the weight stays 0 until the next one: at steps 0 and 3
    # of 10 (weight 0 up to step 6), at step 6
    ramped = make_train(env, spec, planner, dataclasses.replace(config, crowd_ramp=(0.6, 0.8)),
                        controller, controller_weights)
    early = ramped.iterate(ramped.init())[0]
    assert float(jnp.abs(early.crowd_starts.agents).max()) == 0.0

    def at(iteration):
        return ramped.iterate(early._replace(iteration=jnp.asarray(iteration, jnp.int32)))[0]

    assert float(jnp.abs(at(3).crowd_starts.agents).max()) == 0.0
    drawn = jax.vmap(lambda k: env.reset(k, trainer.params, 5))(
        jax.random.split(jax.random.fold_in(early.key, 0xC20D), 2))
    np.testing.assert_array_equal(at(6).crowd_starts.agents, drawn.agents)
    with pytest.raises(MastlError, match="crowd_every"):
        PlannerTrainConfig(crowd_every=0)


@pytest.mark.slow
def test_separation_ramp_starts_at_zero_weight_and_reaches_the_full_weight(spec):
    env = get_env("si")
    controller, controller_weights = get_controller("nominal", env)
    base = PlannerTrainConfig(n_agents=6, batch_size=2, steps=10, learning_rate=1e-2,
                              final_learning_rate=1e-2, lambda_sep=50.0,
                              separation_distance=3.0)
    planner = PlannerConfig(kind="ode")
    trainers = {}  # one compiled trainer per config, for every iteration asked of it

    def losses(config, iterations):
        if config not in trainers:
            trainers[config] = make_train(env, spec, planner, config, controller,
                                          controller_weights)
        trainer = trainers[config]
        state = trainer.init()
        state = state._replace(iteration=jnp.asarray(iterations, jnp.int32))
        return trainer.iterate(state)[1]

    ramped = dataclasses.replace(base, separation_ramp=(0.5, 0.8))
    without = dataclasses.replace(base, lambda_sep=0.0)
    start = losses(ramped, 0)
    assert float(start["separation"]) > 0  # crowded, but not yet weighed
    np.testing.assert_allclose(float(start["loss"]), float(losses(without, 0)["loss"]))
    middle, full = losses(ramped, 6), losses(base, 6)  # 0.6: a third of the way up the ramp
    crowding = float(full["separation"])
    np.testing.assert_allclose(float(middle["loss"]),
                               float(losses(without, 6)["loss"]) + 50.0 / 3 * crowding,
                               rtol=1e-5)
    np.testing.assert_allclose(float(losses(ramped, 8)["loss"]), float(full["loss"]), rtol=1e-6)
    with pytest.raises(MastlError):
        PlannerTrainConfig(separation_ramp=(0.8, 0.5))
    with pytest.raises(MastlError, match="robustness trace"):
        PlannerTrainConfig(robustness_trace="waypoints")
    with pytest.raises(MastlError, match="plan robustness target"):
        PlannerTrainConfig(plan_robustness_target=-0.1)


def _refinement_context(spec):
    """(env, params, compiled spec, LossContext) of test-time refinement on si, area 4."""
    env = get_env("si")
    params = planning_params(env)
    compiled = compile_spec(spec)
    return env, params, compiled, LossContext(compiled, env, params, None, None, 5,
                                              workspace_bounds(spec, 4.0))


def test_refinement_raises_robustness_keeps_the_better_plan_and_vmaps(spec):
    from mastl_cli.planning.refine import refine_waypoints

    env, params, compiled, context = _refinement_context(spec)
    config = PlannerTrainConfig(lambda_sep=1.0, separation_distance=0.3, lambda_workspace=10.0,
                                lambda_length=0.01, robustness_target=0.15)
    starts = planning_episodes(env, params, 4, [0, 1])
    rng = np.random.default_rng(3)
    plans = jnp.asarray(rng.uniform(0.5, 3.5, (2, 4, 5, 2)), jnp.float32)
    # agent 0 of episode 0 already satisfies the spec well: A, A, B, B, B at the centres
    plans = plans.at[0, 0].set(jnp.asarray([[0, 0], [0, 0], [2, 2], [2, 2], [2, 2]],
                                           jnp.float32))
    refine = jax.jit(jax.vmap(lambda p, s: refine_waypoints(p, s, context, config, 60)))
    refined, taken = refine(plans, starts)
    before, after = compiled.robustness(plans), compiled.robustness(refined)
    assert bool(jnp.all(after >= before))  # never worse, agent by agent
    assert float(jnp.mean(after > 0)) > float(jnp.mean(before > 0))
    assert float(jnp.mean(after > 0)) == 1.0
    # where refining did not raise the exact robustness, the plan is the one given
    np.testing.assert_array_equal(refined[0, 0], plans[0, 0])
    one = refine_waypoints(plans[1], jax.tree.map(lambda a: a[1], starts), context, config, 60)
    np.testing.assert_allclose(one.waypoints, refined[1], atol=1e-5)
    assert int(one.steps) == int(taken[1])
    second = plans[1]
    assert refine_waypoints(second, starts, context, config, 0).waypoints is second
    # the first descent runs all its steps (no restart: every agent is satisfied); plans at
    # the centres (robustness 0.5, a box's most) cannot become more robust, and stay
    centred = jnp.broadcast_to(plans[0, 0], plans[1].shape)
    start = jax.tree.map(lambda a: a[1], starts)
    kept = refine_waypoints(centred, start, context, config, 60)
    assert int(kept.steps) == 60
    np.testing.assert_array_equal(kept.waypoints, centred)
    assert int(taken[1]) == 60
    assert float(jnp.min(compiled.robustness(refined[1]))) >= config.robustness_target
    # past the target it goes on and keeps the shortest plan that stays robust by it: a plan
    # robust by 0.05 (A at its edge) with a 3 m detour reaches 0.15 in a step or two, and
    # the detour shrinks over the rest of the descent
    detour = jnp.asarray([[[0.45, 0], [3.5, 0.5], [2, 2], [2, 2], [2, 2]]], jnp.float32)
    alone = jax.tree.map(lambda a: a[:1], start)
    straightened = refine_waypoints(detour, alone, context, config, 60).waypoints
    assert float(compiled.robustness(straightened)[0]) >= config.robustness_target
    before, after = (float(path_lengths(alone.agents[:, :2], p)[0])
                     for p in (detour, straightened))
    # (6.7 m -> 3.7 m; the most robust plan along the same descent is 4.7 m)
    assert after < before - 2.5, (before, after)


def test_refinement_keeps_paths_apart_between_their_waypoints(spec, monkeypatch):
    """Two plans that swap places between waypoints 1 and 2: their waypoints are more than
    the separation distance apart at every plan time, but both pass (1, 1) at time 1.5. The
    checkpoint's separation (waypoints only) does not see it; the loss refinement descends
    does, and refining with it is refining with that separation asked for."""
    from mastl_cli.planning import refine

    env, params, compiled, context = _refinement_context(spec)
    config = PlannerTrainConfig(lambda_sep=1.0, separation_distance=0.3, lambda_workspace=10.0,
                                lambda_length=0.01, robustness_target=0.15)
    assert config.separation_samples == 0
    start = jax.tree.map(lambda a: a[0], planning_episodes(env, params, 2, [0]))
    start = start._replace(agents=start.agents.at[:, :2].set(jnp.asarray([[0.4, -0.2],
                                                                          [-0.2, 0.4]])))
    plan = jnp.asarray([[[0.45, 0], [0.3, 1.7], [1.7, 0.3], [2.2, 2], [2.2, 2]],
                        [[0, 0.45], [1.7, 0.3], [0.3, 1.7], [1.8, 2.2], [1.8, 2.2]]],
                       jnp.float32)
    batch = (plan[None], jax.tree.map(lambda a: a[None], start), context)
    assert float(separation_term(*batch, config)) == 0.0
    assert float(separation_term(*batch, refine.refinement_config(config))) > 0.0
    refined = refine.refine_waypoints(plan, start, context, config, 20).waypoints
    asked = dataclasses.replace(config, separation_samples=refine.REFINE_SEPARATION_SAMPLES)
    np.testing.assert_array_equal(
        refined, refine.refine_waypoints(plan, start, context, asked, 20).waypoints)
    monkeypatch.setattr(refine, "REFINE_SEPARATION_SAMPLES", 0)
    assert not np.array_equal(
        refined, refine.refine_waypoints(plan, start, context, config, 20).waypoints)


def test_refinement_moves_a_robust_plan_off_an_obstacle_across_its_path(spec):
    from mastl_cli.planning.refine import plan_quality, refine_waypoints

    env, params, compiled, context = _refinement_context(spec)
    config = PlannerTrainConfig(lambda_workspace=10.0, lambda_length=0.01,
                                robustness_target=0.15)
    # A, A, then straight across a box at (1, 1) to B, B, B: robust (0.5), but not drivable
    plan = jnp.asarray([[[0, 0], [0, 0], [2, 2], [2, 2], [2, 2]]], jnp.float32)
    obstacles = Obstacles(jnp.asarray([[1.0, 1.0]]), jnp.asarray([[0.2, 0.2]]),
                          jnp.asarray([0.3]))
    start = jax.tree.map(lambda a: a[0], _one_agent_episode((0.1, -0.1), obstacles))
    clearance = path_clearance(start.agents[:, :2], plan, obstacles)
    assert float(clearance[0]) < 0
    quality = plan_quality(compiled.robustness(plan), clearance, jnp.zeros(1), config)
    assert float(quality[0]) < 0.15 + float(clearance[0]) - 0.2 + 1e-6
    refined = refine_waypoints(plan, start, context, config, 60)
    assert float(path_clearance(start.agents[:, :2], refined.waypoints, obstacles)[0]) >= 0.2
    assert float(compiled.robustness(refined.waypoints)[0]) >= 0.15
    # without the obstacle term the plan is as robust as a plan gets (0.5), and stays
    blind = dataclasses.replace(config, lambda_obstacle=0.0)
    kept = refine_waypoints(plan, start, context, blind, 60)
    np.testing.assert_array_equal(kept.waypoints, plan)


def test_refinement_brings_a_robust_plan_back_inside_the_workspace(spec):
    from mastl_cli.planning.refine import plan_quality, refine_waypoints

    env, params, compiled, context = _refinement_context(spec)
    config = PlannerTrainConfig(lambda_workspace=10.0, lambda_length=0.01,
                                robustness_target=0.15)
    # robust (0.5: A at waypoint 0, B from 2 on), but waypoint 1 is 0.2 m beyond the edge
    # where plans count as outside (x = -0.5; region A reaches it)
    plan = jnp.asarray([[[0, 0], [-0.7, 0], [2, 2], [2, 2], [2, 2]]], jnp.float32)
    start = jax.tree.map(lambda a: a[0], _one_agent_episode((0.1, -0.1), Obstacles(
        jnp.zeros((0, 2)), jnp.zeros((0, 2)), jnp.zeros((0,)))))
    overshoot = plan_overshoot(plan, context)
    np.testing.assert_allclose(overshoot, [0.2], atol=1e-6)
    quality = plan_quality(compiled.robustness(plan), jnp.full(1, jnp.inf), overshoot, config)
    np.testing.assert_allclose(quality, [0.15 - 0.2], atol=1e-6)
    refined = refine_waypoints(plan, start, context, config, 60)
    assert float(plan_overshoot(refined.waypoints, context)[0]) == 0.0
    assert float(compiled.robustness(refined.waypoints)[0]) >= 0.15
    # without the workspace term the plan is as robust as a plan gets (0.5), and stays
    blind = dataclasses.replace(config, lambda_workspace=0.0)
    kept = refine_waypoints(plan, start, context, blind, 60)
    np.testing.assert_array_equal(kept.waypoints, plan)
    # a waypoint that one step cannot bring back (1 m past the edge, the steps about 0.1 m)
    # is pulled onto the edge at the end, since the spec does not need it there
    far = plan.at[0, 1].set(jnp.asarray([-1.5, 0.0]))
    pulled = refine_waypoints(far, start, context, config, 1).waypoints
    assert float(plan_overshoot(pulled, context)[0]) == 0.0
    assert float(jnp.min(pulled[0, 1])) == -0.5
    assert float(compiled.robustness(pulled)[0]) >= 0.15
    assert float(plan_overshoot(refine_waypoints(far, start, context, blind, 1).waypoints,
                                context)[0]) > 0.5  # no workspace term: nothing pulls it
    # inside the edge (the area grown by 0.5 m) is inside; a region beyond it widens it
    inside = plan.at[0, 1].set(jnp.asarray([4.4, 4.45]))
    assert float(plan_overshoot(inside, context)[0]) == 0.0
    wide = context._replace(workspace=((-0.5, -0.5), (6.0, 4.0)))
    for point, expected in (((5.9, 2.0), 0.0), ((6.3, 2.0), 0.3), ((2.0, 4.8), 0.3)):
        far = plan.at[0, 1].set(jnp.asarray(point))
        np.testing.assert_allclose(plan_overshoot(far, wide), [expected], atol=1e-6)


@pytest.mark.slow
def test_validation_keeps_the_weights_that_planned_held_out_episodes_best(spec):
    from mastl_cli.planning.train_planner import held_out_episodes

    env = get_env("si")
    controller, controller_weights = get_controller("nominal", env)
    planner = PlannerConfig(kind="ode")
    config = PlannerTrainConfig(n_agents=3, batch_size=2, steps=6, learning_rate=5e-2,
                                final_learning_rate=5e-2, validate_every=2,
                                validation_episodes=4, achievability="none")
    trainer = make_train(env, spec, planner, config, controller, controller_weights)
    held_out = held_out_episodes(env, trainer.params, config)
    compiled = compile_spec(spec)
    state = trainer.init()
    scores, weights = {}, {}
    for _ in range(6):
        state, metrics = trainer.iterate(state)
        step = int(state.iteration)
        if step % 2 == 0:  # brute force: plan the held-out episodes with these weights
            plans = jax.vmap(lambda s: plan_waypoints(state.weights, s, env, trainer.params,
                                                      planner, 4))(held_out)
            scores[step] = float(jnp.mean(compiled.robustness(plans) > 0))
            weights[step] = state.weights
    best = max(scores, key=lambda k: (scores[k], -k))  # the earliest of the best
    assert int(state.best_iteration) == best
    np.testing.assert_allclose(float(state.best_satisfied), scores[best])
    for got, want in zip(jax.tree.leaves(state.best_weights), jax.tree.leaves(weights[best])):
        np.testing.assert_array_equal(got, want)
    # the held-out episodes are not the training stream's
    first_batch = jax.vmap(lambda k: env.reset(k, trainer.params, 3))(
        jax.random.split(jax.random.split(trainer.init().key, 2)[1], 2))
    assert not np.allclose(first_batch.agents[0], held_out.agents[0])


def test_restart_copies_the_nearest_satisfied_plan_of_the_same_group(spec):
    from mastl_cli.planning.refine import RESTART_SHIFT, agent_groups, restart_plan
    from mastl_cli.stl.robustness import CompiledTeam

    compiled = compile_spec(spec)
    np.testing.assert_array_equal(agent_groups(compiled, 3), [0, 0, 0])
    np.testing.assert_array_equal(agent_groups(CompiledTeam((compiled, compiled), (1, 0, 1)), 3),
                                  [1, 0, 1])

    best = jnp.arange(5 * 3 * 2, dtype=jnp.float32).reshape(5, 3, 2)
    quality = jnp.asarray([0.2, -0.1, 0.3, -0.01, -0.5])
    starts = jnp.asarray([[0.0, 0.0], [0.0, 1.0], [3.0, 0.0], [3.0, 1.0], [1.0, 1.0]])
    groups = jnp.asarray([0, 0, 0, 0, 1])
    plans, any_restart = restart_plan(best, quality, starts, groups)
    assert bool(any_restart)
    # agent 1 is nearest agent 0, agent 3 nearest agent 2; each copy moves towards its start
    np.testing.assert_allclose(plans[1], best[0] + jnp.asarray([0.0, RESTART_SHIFT]))
    np.testing.assert_allclose(plans[3], best[2] + jnp.asarray([0.0, RESTART_SHIFT]))
    # satisfied agents keep theirs; agent 4's group has no satisfied agent, so it keeps its own
    for kept in (0, 2, 4):
        np.testing.assert_array_equal(plans[kept], best[kept])
    _, none = restart_plan(best, jnp.abs(quality) + 0.1, starts, groups)
    assert not bool(none)


def test_an_agent_refinement_cannot_fix_restarts_from_a_satisfied_neighbour(spec):
    from mastl_cli.planning.refine import RESTART_SHIFT, refine_waypoints

    env, params, compiled, context = _refinement_context(spec)
    config = PlannerTrainConfig(lambda_sep=1.0, separation_distance=0.3,
                                robustness_target=0.15)
    start = jax.tree.map(lambda a: a[0], planning_episodes(env, params, 2, [0]))
    # agent 0 satisfies the spec (A, A, B, B, B at the centres); agent 1 visits B, then A
    plans = jnp.asarray([[[0, 0], [0, 0], [2, 2], [2, 2], [2, 2]],
                         [[2, 2], [2, 2], [0, 0], [0, 0], [0, 0]]], jnp.float32)
    assert float(compiled.robustness(plans)[1]) < 0
    # steps too small to move agent 1's plan: only the restart can satisfy it
    refined = jax.jit(lambda p, s: refine_waypoints(p, s, context, config, 10,
                                                    learning_rate=1e-6))(plans, start)
    assert float(compiled.robustness(refined.waypoints)[1]) > 0.3
    towards = start.agents[1, :2] - start.agents[0, :2]
    shift = RESTART_SHIFT * towards / jnp.linalg.norm(towards)
    np.testing.assert_allclose(refined.waypoints[1], plans[0] + shift, atol=1e-4)
    np.testing.assert_array_equal(refined.waypoints[0], plans[0])
    assert int(refined.steps) == 11  # the first descent's 10, and one step of the restart
