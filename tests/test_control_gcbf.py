"""GCBF+: labels on constructed scenes, finite losses, a tiny training run, resume, loading."""

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mastl_cli.control.checkpoints import load_gcbf
from mastl_cli.control.gcbf import (
    GcbfConfig,
    GcbfController,
    GcbfQpController,
    cbf_values,
    gcbf_loss,
    init_weights,
    own_barrier_condition,
    policy_outputs,
    safe_labels,
    unsafe_agents,
)
from mastl_cli.control.train_gcbf import (
    TrainConfig,
    draw_replay,
    empty_replay,
    make_train,
    push_unsafe,
    run_training,
)
from mastl_cli.envs import EnvState, Obstacles, get_env
from mastl_cli.io.checkpoint import CheckpointError
from mastl_cli.nn.gnn import GnnConfig

TINY = GcbfConfig(gnn=GnnConfig(width=8), head_width=8, label_horizon=4)
TINY_TRAIN = TrainConfig(n_agents=3, n_obstacles=1, n_envs=2, rollout_steps=4,
                         episode_steps=8, updates_per_iteration=2, batch_size=4, iterations=4)
NO_OBSTACLES = Obstacles(jnp.zeros((0, 2)), jnp.zeros((0, 2)), jnp.zeros((0,)))


def scene(env, agents, obstacles=NO_OBSTACLES):
    agents = jnp.asarray(agents, jnp.float32)
    return EnvState(agents, agents[:, :2] + 1.0, obstacles)


@pytest.mark.slow
# jitted (one compilation per env and scene shape): eager, the graphs' op-by-op dispatch took
# 12 s of the suite
@partial(jax.jit, static_argnums=(0, 2))
def scene_labels(env, state, params):
    return unsafe_agents(state, env.graph(state, params), env, params, GcbfConfig())


def test_unsafe_labels_on_constructed_scenes():
    di = get_env("di")
    p = di.params
    # 0 and 1 touch; 2 drives at 3 (3.5 radii apart, closing); 4 drives away from 5
    agents = [[1.0, 1.0, 0, 0], [1.09, 1.0, 0, 0],
              [2.0, 2.0, 0.3, 0], [2.175, 2.0, 0, 0],
              [3.0, 1.0, -0.3, 0], [3.15, 1.0, 0, 0]]
    unsafe = scene_labels(di, scene(di, agents), p)
    assert unsafe.tolist() == [True, True, True, True, False, False]
    # the single integrator has no velocity: only contact counts
    si = get_env("si")
    unsafe = scene_labels(si, scene(si, [row[:2] for row in agents]), si.params)
    assert unsafe.tolist() == [True, True, False, False, False, False]
    # an obstacle straight ahead of a Dubins car is unsafe, behind it is not
    dubins = get_env("dubins")
    wall = Obstacles(jnp.array([[1.2, 1.0]]), jnp.array([[0.05, 0.5]]), jnp.array([0.0]))
    ahead = scene(dubins, [[1.02, 1.0, 0.0, 0.5]], wall)  # the face is 0.13 = 2.6r ahead
    behind = scene(dubins, [[1.02, 1.0, np.pi, 0.5]], wall)
    for state, expected in ((ahead, True), (behind, False)):
        assert bool(scene_labels(dubins, state, dubins.params)[0]) is expected


def test_safe_labels_match_a_loop():
    rng = np.random.default_rng(0)
    unsafe = rng.random((20, 3)) < 0.15
    for horizon in (1, 4, 32):
        expected = np.array([[not unsafe[t:t + horizon, i].any() for i in range(3)]
                             for t in range(20)])
        np.testing.assert_array_equal(safe_labels(jnp.asarray(unsafe), horizon), expected)


@pytest.mark.parametrize("env_name", ["si", "di", "dubins"])
@pytest.mark.slow
def test_loss_is_finite_on_edge_cases(env_name):
    env = get_env(env_name)
    weights = init_weights(jax.random.PRNGKey(0), env, TINY)
    dim = env.state_dim
    on_goal = np.zeros((3, dim))
    on_goal[:, :2] = [[1.0, 1.0], [1.0, 1.0], [1.05, 1.0]]  # two agents on the same spot
    state = EnvState(jnp.asarray(on_goal, jnp.float32), jnp.asarray(on_goal[:, :2], jnp.float32),
                     Obstacles(jnp.array([[1.0, 1.0]]), jnp.array([[0.1, 0.1]]),
                               jnp.array([0.3])))
    batch = jax.tree.map(lambda a: a[None], state)
    labels = jnp.array([[True, False, True]])

    def loss(w):
        return gcbf_loss(w, w["cbf"], batch, labels, ~labels, env, env.params, TINY)

    (value, metrics), grads = jax.jit(jax.value_and_grad(loss, has_aux=True))(weights)
    assert np.isfinite(float(value))
    assert all(np.isfinite(float(v)) for v in metrics.values())
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))


@pytest.mark.slow
def test_tiny_training_runs_and_changes_the_weights():
    env = get_env("di")
    trainer = make_train(env, TINY, TINY_TRAIN)
    state = trainer.init()
    first = state.weights
    for _ in range(3):
        state, metrics = trainer.iterate(state)
    assert int(state.iteration) == 3
    assert all(np.isfinite(float(v)) for v in metrics.values())
    changed = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), first, state.weights)
    assert any(jax.tree.leaves(changed))


@pytest.mark.slow
def test_resume_is_bit_for_bit(tmp_path):
    env = get_env("si")
    config = dataclasses.replace(TINY_TRAIN, unsafe_replay=4, unsafe_batch=2)
    straight = run_training(env, TINY, config, tmp_path / "straight")
    calls = {"n": 0}

    def stop_after_two():
        calls["n"] += 1
        return calls["n"] > 2

    halted = run_training(env, TINY, config, tmp_path / "resumed", should_stop=stop_after_two)
    assert int(halted.iteration) == 2
    resumed = run_training(env, TINY, config, tmp_path / "resumed", resume=True)
    assert int(resumed.iteration) == 4
    same = jax.tree.map(lambda a, b: bool(jnp.all(a == b)), (straight.weights, straight.replay),
                        (resumed.weights, resumed.replay))
    assert all(jax.tree.leaves(same))
    controller, weights, metadata = load_gcbf(tmp_path / "resumed", env)
    assert metadata["iterations_done"] == 4 and metadata["env"] == "si"


@pytest.mark.slow
def test_checkpoint_for_another_env_or_config_is_refused(tmp_path):
    env = get_env("si")
    run_training(env, TINY, dataclasses.replace(TINY_TRAIN, iterations=1), tmp_path / "si")
    with pytest.raises(CheckpointError, match="trained for env 'si', not 'dubins'"):
        load_gcbf(tmp_path / "si", get_env("dubins"))
    with pytest.raises(CheckpointError):
        run_training(env, TINY, dataclasses.replace(TINY_TRAIN, batch_size=2), tmp_path / "si",
                     resume=True)


def _crowded_dubins(n_agents=6, seed=4):
    env = get_env("dubins")
    params = dataclasses.replace(env.params, n_obstacles=2)
    state = env.reset(jax.random.PRNGKey(seed), params, n_agents)
    # pack the agents into a 1 m square, moving, so that they are each other's neighbours
    rng = np.random.default_rng(seed)
    agents = state.agents.at[:, :2].set(jnp.asarray(rng.uniform(1.0, 2.0, (n_agents, 2)),
                                                    jnp.float32))
    return env, params, state._replace(agents=agents.at[:, 3].set(0.5))


@pytest.mark.slow
def test_own_barrier_condition_is_the_jacobian_diagonal():
    env, params, state = _crowded_dubins()
    weights = init_weights(jax.random.PRNGKey(1), env, TINY)
    actions = jnp.asarray(np.random.default_rng(0).uniform(-0.5, 0.5, (6, 2)), jnp.float32)
    gain, offset = jax.jit(lambda a: own_barrier_condition(weights["cbf"], state, a, env,
                                                           params, 0.7))(actions)

    @jax.jit
    def h_next(step_actions):  # every agent moves: the full graph, nothing frozen
        return cbf_values(weights["cbf"], env.graph(env.step(state, step_actions, params),
                                                    params))

    jacobian = jax.jit(jax.jacrev(h_next))(actions)  # [N out, N in, A]
    assert np.abs(np.asarray(jacobian)).max() > 1e-4  # the test sees a non-trivial CBF
    np.testing.assert_allclose(gain, jacobian[np.arange(6), np.arange(6)] / params.dt,
                               rtol=1e-4, atol=1e-6)
    h = cbf_values(weights["cbf"], env.graph(state, params))
    condition = (h_next(actions) - h) / params.dt + 0.7 * h
    np.testing.assert_allclose(jnp.sum(gain * actions, -1) + offset, condition, rtol=1e-4,
                               atol=1e-5)


@pytest.mark.slow
def test_gcbf_qp_moves_only_the_actions_that_break_the_learned_condition():
    env, params, state = _crowded_dubins()
    weights = init_weights(jax.random.PRNGKey(2), env, TINY)
    # jitted, the three of them: eager, their op-by-op dispatch took 9 s of the suite
    act = jax.jit(lambda c, w, s: c(w, s, params), static_argnums=0)
    policy = act(GcbfController(env), weights, state)
    actions = act(GcbfQpController(env, alpha=1.0, slack_weight=1e3), weights, state)
    gain, offset = jax.jit(lambda w, s, u: own_barrier_condition(w, s, u, env, params, 1.0))(
        weights["cbf"], state, policy)
    limit = np.asarray(env.action_limit(params))
    for i in range(6):  # each agent's projection by hand
        g, u, b = np.asarray(gain[i], np.float64), np.asarray(policy[i], np.float64), \
            float(offset[i])
        violation = max(-(g @ u + b), 0.0)
        expected = np.clip(u + violation / (g @ g + 1e-3) * g, -limit, limit)
        np.testing.assert_allclose(actions[i], expected, rtol=1e-4, atol=1e-5)
        if violation == 0.0:
            assert np.array_equal(actions[i], policy[i])
    assert not np.allclose(actions, policy)  # this untrained CBF does object somewhere


def _labelled_states(count, n_agents=2):
    """States whose first agent's x is the state's index, so a slot tells where it came from."""
    agents = jnp.zeros((count, n_agents, 2)).at[:, 0, 0].set(jnp.arange(count, dtype=float))
    states = EnvState(agents, agents + 1.0, jax.tree.map(
        lambda x: jnp.broadcast_to(x, (count,) + x.shape), NO_OBSTACLES))
    return states, jnp.zeros((count, n_agents), bool)


def test_unsafe_replay_keeps_only_unsafe_states_and_wraps_around():
    capacity, most = 5, 3
    states, safe = _labelled_states(8)
    replay = empty_replay(jax.tree.map(lambda x: x[0], states), 2, capacity)
    push = jax.jit(lambda *args: push_unsafe(*args, most))
    kept = []  # the slots written, in order
    cursor = 0
    for round_, unsafe_rows in enumerate([[1, 6], [0, 2, 4, 7], [], [3]]):
        unsafe = jnp.zeros((8, 2), bool).at[jnp.asarray(unsafe_rows, int), 1].set(True)
        replay = push(replay, states, safe, unsafe, jax.random.PRNGKey(round_))
        assert int(replay.cursor) == (cursor + min(len(unsafe_rows), most)) % capacity
        for k in range(min(len(unsafe_rows), most)):
            slot = (cursor + k) % capacity
            source = int(replay.states.agents[slot, 0, 0])
            assert source in unsafe_rows  # only states that held an unsafe agent
            assert bool(replay.unsafe[slot, 1]) and not bool(replay.unsafe[slot, 0])
            kept.append(slot)
        cursor = int(replay.cursor)
    filled = np.asarray(replay.filled)
    assert filled.sum() == len(set(kept)) == capacity  # 2 + 3 + 0 + 1 = 6 writes, 5 slots
    drawn, _, drawn_unsafe = draw_replay(replay, jax.random.PRNGKey(9), 64)
    assert bool(jnp.all(jnp.any(drawn_unsafe, axis=1)))  # every draw is a written slot
    assert drawn.agents.shape == (64, 2, 2)


def test_unsafe_replay_draws_unlabelled_copies_before_anything_is_written():
    states, _ = _labelled_states(3)
    replay = empty_replay(jax.tree.map(lambda x: x[1], states), 2, 4)
    drawn, drawn_safe, drawn_unsafe = draw_replay(replay, jax.random.PRNGKey(0), 6)
    assert not bool(jnp.any(drawn_safe | drawn_unsafe))
    assert bool(jnp.all(drawn.agents == states.agents[1]))


def test_unlabelled_h_dot_moves_the_cbf_only_where_configured():
    env = get_env("si")
    params = dataclasses.replace(env.params, n_rays=4)
    agents = jnp.asarray([[1.0, 1.0], [1.2, 1.05], [0.9, 1.25]])
    batch = jax.tree.map(lambda x: x[None], scene(env, agents))
    unlabelled = jnp.zeros((1, 3), bool)
    safe = unlabelled.at[0, 0].set(True)
    norms = {}
    for fits in (True, False):
        # a margin that keeps every h_dot hinge active
        config = dataclasses.replace(TINY, unlabelled_h_dot_fits_cbf=fits, coef_h_dot=1.0,
                                     margin=10.0)
        weights = init_weights(jax.random.PRNGKey(1), env, config)

        @jax.jit
        def grads(labels, config=config, weights=weights):
            return jax.grad(lambda w: gcbf_loss(w, weights["cbf"], batch, labels, unlabelled,
                                                env, params, config)[0])(weights)

        unlabelled_grads, labelled_grads = grads(unlabelled), grads(safe)
        norms[fits] = [float(optax.tree.norm(g)) for g in (
            unlabelled_grads["cbf"], unlabelled_grads["policy"], labelled_grads["cbf"])]
    assert norms[True][0] > 1e-6 and norms[False][0] == 0.0  # the CBF, unlabelled agents
    assert min(norms[True][1], norms[False][1]) > 1e-6  # the policy always learns
    assert min(norms[True][2], norms[False][2]) > 1e-6  # a labelled agent moves the CBF


def test_batched_controller_skips_only_masked_neighbour_slots():
    # episodes from sparse (a few neighbours) to a crowd (more than 4 within the sensing
    # radius), so that vmapped over the episode axis both a cut graph and the full one run
    env = get_env("dubins")
    params = dataclasses.replace(env.params, area_size=2.0, n_obstacles=3)  # LiDAR slots too
    weights = init_weights(jax.random.PRNGKey(0), env, GcbfConfig(gnn=GnnConfig(width=16)))
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    states = jax.vmap(lambda key: env.reset(key, params, 6))(keys)
    agents = states.agents.at[2, :, :2].set(
        jnp.array([[1.0, 1.0], [1.1, 1.0], [1.0, 1.1], [0.9, 1.0], [1.0, 0.9], [1.1, 1.1]]))
    states = states._replace(agents=agents)
    controller = GcbfController(env)
    batched = controller.for_rollouts("episodes")
    each = jax.jit(jax.vmap(lambda s: controller(weights, s, params)))(states)
    together = jax.jit(jax.vmap(lambda s: batched(weights, s, params), axis_name="episodes"))
    np.testing.assert_allclose(together(states), each, rtol=1e-5, atol=1e-6)
    sparse = jax.tree.map(lambda a: a[:2], states)  # at most a few neighbours: a cut graph
    np.testing.assert_allclose(together(sparse), each[:2], rtol=1e-5, atol=1e-6)
    graph = env.graph(jax.tree.map(lambda a: a[2], states), params)
    assert int(jnp.max(jnp.sum(graph.neighbour_mask, axis=1))) == 5
    cut = graph.with_neighbour_slots(5)
    assert cut.edge_features.shape[1] == graph.edge_features.shape[1] - 3
    np.testing.assert_allclose(policy_outputs(weights["policy"], cut),
                               policy_outputs(weights["policy"], graph), rtol=1e-5, atol=1e-6)
