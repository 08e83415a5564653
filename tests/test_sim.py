"""Closed loop: the waypoint rule, safety book-keeping and metrics, against NumPy loops."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.control import NominalController
from mastl_cli.dsl import parse_spec
from mastl_cli.envs import EnvState, Obstacles, get_env
from mastl_cli.sim import FollowConfig, agent_outcomes, simulate, summarize
from mastl_cli.stl import compile_spec

NO_OBSTACLES = Obstacles(jnp.zeros((0, 2)), jnp.zeros((0, 2)), jnp.zeros((0,)))


def episode(starts, waypoints, env):
    starts = jnp.asarray(starts, jnp.float32)
    rest = jnp.zeros((starts.shape[0], env.state_dim - 2))
    state = EnvState(jnp.concatenate([starts, rest], 1), jnp.asarray(waypoints)[:, 0],
                     NO_OBSTACLES)
    return jax.tree.map(lambda a: a[None], state), jnp.asarray(waypoints, jnp.float32)[None]


class Still:
    """A controller that never moves (hashable, as controllers must be)."""

    def __hash__(self):
        return 0

    def __eq__(self, other):
        return isinstance(other, Still)

    def __call__(self, weights, state, params):
        return jnp.zeros((state.agents.shape[0], 2))


def test_agent_sitting_on_its_waypoints_reaches_each_at_k_times_index_plus_one():
    env = get_env("si")
    k, length = 7, 4
    waypoints = np.tile(np.array([[[1.0, 1.0]]]), (1, length + 1, 1))
    states, wps = episode([[1.0, 1.0]], waypoints, env)
    rollout = simulate(env, env.params, states, wps, k, Still(), config=FollowConfig(chunk=9))
    assert rollout.final.reach_step[0, 0].tolist() == [k * (t + 1) for t in range(length + 1)]
    assert int(rollout.final.target[0, 0]) == length + 1


def test_unreachable_waypoint_stops_progress():
    env = get_env("si")
    waypoints = np.array([[[1.0, 1.0], [3.0, 3.0], [1.0, 1.0]]])
    states, wps = episode([[1.0, 1.0]], waypoints, env)
    rollout = simulate(env, env.params, states, wps, 5, Still())
    assert rollout.final.reach_step[0, 0].tolist() == [5, -1, -1]


def _reference_si_rollout(start, waypoints, k, horizon, params, goal_radius):
    """Plain NumPy: SI under its LQR u_ref with the paper's waypoint rule."""
    position = np.array(start, float)
    target, reach = 0, [-1] * len(waypoints)
    for step in range(horizon + 1):
        if target < len(waypoints) and np.linalg.norm(position - waypoints[target]) < goal_radius \
                and step >= k * (target + 1):
            reach[target] = step
            target += 1
        if target >= len(waypoints):
            break
        error = position - waypoints[target]
        norm = np.linalg.norm(error)
        if norm > params.reference_error_cap:
            error = error * params.reference_error_cap / norm
        velocity = np.clip(-params.lqr_gain * error, -params.max_speed, params.max_speed)
        position = position + params.dt * velocity
    return reach


def test_waypoint_rule_matches_a_numpy_loop():
    env = get_env("si")
    waypoints = np.array([[0.5, 0.5], [1.5, 0.5], [1.5, 1.8], [0.4, 1.0]])
    k = 20
    states, wps = episode([[0.2, 0.3]], waypoints[None], env)
    config = FollowConfig()
    rollout = simulate(env, env.params, states, wps, k, NominalController(env), config=config)
    horizon = config.horizon(len(waypoints) - 1, k)
    expected = _reference_si_rollout([0.2, 0.3], waypoints, k, horizon, env.params, 0.3)
    assert rollout.final.reach_step[0, 0].tolist() == expected
    assert min(expected) > 0


def test_collision_counts_only_before_finishing():
    env = get_env("si")
    # two agents swap places through each other: the nominal controller does not avoid
    waypoints = np.array([[[2.0, 1.0], [2.0, 1.0]], [[1.0, 1.0], [1.0, 1.0]]])
    states, wps = episode([[1.0, 1.0], [2.0, 1.0]], waypoints, env)
    rollout = simulate(env, env.params, states, wps, 10, NominalController(env), record=True)
    assert rollout.final.unsafe[0].tolist() == [True, True]
    distances = np.asarray(rollout.records.agent_distance[0])
    assert distances.min() < 2 * env.params.agent_radius
    # agent 0 finishes on its spot at step 40; agent 1 later drives through it: only the
    # active agent's collision counts
    through = np.array([[[2.0, 1.0], [2.0, 1.0]], [[3.0, 1.0], [3.0, 1.0]]])
    states, wps = episode([[2.0, 1.0], [0.0, 1.0]], through, env)
    rollout = simulate(env, env.params, states, wps, 20, NominalController(env), record=True)
    assert int(rollout.final.reach_step[0, 0, -1]) == 40
    distance = np.asarray(rollout.records.agent_distance[0, :, 0])
    assert distance[:41].min() > 0.1 and distance[41:].min() < 0.1
    assert rollout.final.unsafe[0].tolist() == [False, True]


def test_a_stopped_agent_stands_where_it_finished_and_a_yielding_one_keeps_station():
    env = get_env("si")
    waypoints = np.array([[[1.0, 1.0], [1.0, 1.0]]])
    states, wps = episode([[0.2, 1.0]], waypoints, env)
    runs = {mode: simulate(env, env.params, states, wps, 1, NominalController(env),
                           config=FollowConfig(horizon_factor=400, finished_agents=mode)).final
            for mode in ("stop", "yield")}
    for name in ("reach_step", "reach_position", "unsafe", "target"):
        assert np.array_equal(getattr(runs["stop"], name), getattr(runs["yield"], name))
    reached_at = np.asarray(runs["stop"].reach_position[0, 0, -1])
    assert 0.25 < np.linalg.norm(reached_at - waypoints[0, -1]) < 0.3
    assert np.allclose(runs["stop"].env.agents[0, 0, :2], reached_at)
    assert np.linalg.norm(runs["yield"].env.agents[0, 0, :2] - waypoints[0, -1]) < 0.01


class Repel:
    """SI velocities: toward the goal, plus a push away from every agent within 0.3 m."""

    def __hash__(self):
        return 1

    def __eq__(self, other):
        return isinstance(other, Repel)

    def __call__(self, weights, state, params):
        position = state.agents[:, :2]
        offset = position[:, None] - position[None]
        distance = jnp.linalg.norm(offset, axis=-1) + jnp.eye(position.shape[0])
        push = jnp.sum(jnp.where((distance < 0.3)[..., None], offset / distance[..., None],
                                 0.0), axis=1)
        return jnp.clip(2.0 * (state.goals - position) + 2.0 * push, -1.0, 1.0)


def test_a_yielding_finished_agent_gives_way_and_comes_back():
    env = get_env("si")
    # agent 0 finishes on (2, 1); agent 1 then drives past that spot to (3, 1.1)
    waypoints = np.array([[[2.0, 1.0], [2.0, 1.0]], [[3.0, 1.1], [3.0, 1.1]]])
    states, wps = episode([[2.0, 1.0], [0.0, 1.1]], waypoints, env)
    for mode, gives_way in (("stop", False), ("yield", True)):
        rollout = simulate(env, env.params, states, wps, 20, Repel(), record=True,
                           config=FollowConfig(horizon_factor=30, finished_agents=mode))
        away = np.linalg.norm(np.asarray(rollout.records.agents[0, :, 0, :2]) - [2.0, 1.0],
                              axis=-1)
        assert rollout.final.target[0].tolist() == [2, 2]
        assert int(rollout.final.reach_step[0, 0, -1]) == 40  # before agent 1 comes by
        assert (away.max() > 0.05) == gives_way, mode
        assert away[-1] < 0.01  # a yielding agent comes back to its last waypoint


def test_metrics_count_episode_agent_pairs():
    env = get_env("si")
    spec = parse_spec("plan length = 1, interval = 5\nregion A = box(center=(1, 1), size=1)\n"
                      "spec = eventually[0, 1] in(A)\n")
    # agent 0 reaches A; agent 1's waypoints are outside A (reached, but spec violated)
    waypoints = np.array([[[1.0, 1.0], [1.0, 1.0]], [[3.0, 3.0], [3.0, 3.0]]])
    states, wps = episode([[1.0, 1.0], [3.0, 3.0]], waypoints, env)
    rollout = simulate(env, env.params, states, wps, 5, NominalController(env))
    outcome = agent_outcomes(rollout.final, compile_spec(spec))
    assert outcome.finished[0].tolist() == [True, False]
    assert outcome.reach_step[0].tolist() == [10, 10]
    summary = summarize(outcome)
    assert (summary.finish_rate, summary.safety_rate, summary.success_rate) == (0.5, 1.0, 0.5)
    assert summary.ttr == 10.0 and summary.pairs == 2


@pytest.mark.slow
def test_rollout_is_deterministic_and_vmaps_over_seeds():
    env = get_env("dubins")
    params = dataclasses.replace(env.params, n_obstacles=3)
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    starts = jax.vmap(lambda key: env.reset(key, params, 5))(keys)
    waypoints = jnp.broadcast_to(starts.goals[:, :, None, :], (4, 5, 3, 2))
    run = lambda: simulate(env, params, starts, waypoints, 10, NominalController(env),
                           record=True, config=FollowConfig(chunk=64))
    first, second = run(), run()
    np.testing.assert_array_equal(first.records.agents, second.records.agents)
    assert first.records.agents.shape == (4, 5 * 10 * 2 + 1, 5, 4)
    # episode 2 alone gives the same as inside the batch
    alone = simulate(env, params, jax.tree.map(lambda a: a[2:3], starts), waypoints[2:3], 10,
                     NominalController(env), record=True, config=FollowConfig(chunk=64))
    np.testing.assert_allclose(alone.records.agents[0], first.records.agents[2], atol=1e-5)


def test_gcbf_rollouts_alone_and_in_a_batch_agree():
    # a batch of one runs without vmap, and the policy cuts masked neighbour slots by the
    # batch's busiest agent: neither may change what an episode does
    from mastl_cli.control import resolve_controller

    env = get_env("dubins")
    params = dataclasses.replace(env.params, area_size=2.0)
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    starts = jax.vmap(lambda key: env.reset(key, params, 12))(keys)
    waypoints = jnp.broadcast_to(starts.goals[:, :, None, :], (3, 12, 3, 2))
    controller, weights, _ = resolve_controller("gcbf+", env)
    config = FollowConfig(chunk=64, horizon_factor=1)
    batch = simulate(env, params, starts, waypoints, 10, controller, weights, config, True)
    for episode in range(3):
        alone = simulate(env, params, jax.tree.map(lambda a: a[episode:episode + 1], starts),
                         waypoints[episode:episode + 1], 10, controller, weights, config, True)
        np.testing.assert_allclose(alone.records.agents[0], batch.records.agents[episode],
                                   atol=1e-4)


def test_finished_agents_stop():
    env = get_env("di")
    waypoints = np.array([[[1.0, 1.0], [1.2, 1.0]]])
    states, wps = episode([[1.0, 1.0]], waypoints, env)
    rollout = simulate(env, env.params, states, wps, 5, NominalController(env), record=True,
                       config=FollowConfig(finished_agents="stop"))
    agents = np.asarray(rollout.records.agents[0, :, 0])
    finish = int(rollout.final.reach_step[0, 0, -1])
    assert finish > 0
    assert np.all(agents[finish + 1:] == agents[finish + 1])
    assert np.all(agents[finish + 1:, 2:] == 0.0)
