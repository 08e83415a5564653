"""The K-nearest graph against a brute-force neighbour search in NumPy; 400 agents take the
cell-list search (see mastl_cli.envs.neighbours), the smaller teams the dense one."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.envs import AGENT, GOAL, LIDAR_HIT, EnvState, get_env, lidar_scan, sample_obstacles


def numpy_embedding(name, agents):
    if name == "dubins":
        x, y, theta, v = agents.T
        return np.stack([x, y, v * np.cos(theta), v * np.sin(theta)], axis=1)
    return agents


def random_state(name, seed, n_agents, area_size):
    env = get_env(name)
    keys = jax.random.split(jax.random.PRNGKey(seed), 4)
    positions = jax.random.uniform(keys[0], (n_agents, 2), minval=0.0, maxval=area_size)
    rest = jax.random.uniform(keys[1], (n_agents, env.state_dim - 2), minval=-0.5, maxval=0.5)
    goals = jax.random.uniform(keys[2], (n_agents, 2), minval=0.0, maxval=area_size)
    obstacles = sample_obstacles(keys[3], 4, area_size, (0.1, 0.6))
    return EnvState(jnp.concatenate([positions, rest], axis=1), goals, obstacles)


@pytest.mark.parametrize("name,n_agents,area_size", [
    ("si", 40, 1.5), ("di", 40, 1.5), ("dubins", 40, 1.5), ("si", 3, 0.5), ("di", 400, 7.0)])
@pytest.mark.slow
def test_graph_matches_brute_force_neighbour_search(name, n_agents, area_size):
    env = get_env(name)
    params = dataclasses.replace(env.params, area_size=area_size)
    k, radius = params.max_neighbours, params.sensing_radius
    state = random_state(name, seed=n_agents, n_agents=n_agents, area_size=area_size)
    graph = jax.jit(env.graph)(state, params)

    agents = np.asarray(state.agents, dtype=np.float64)
    embedding = numpy_embedding(name, agents)
    edge_dim = embedding.shape[1]
    n_slots = k + 1 + params.n_rays
    assert graph.edge_features.shape == (n_agents, n_slots, edge_dim)
    neighbour_mask = np.asarray(graph.neighbour_mask)
    neighbour_indices = np.asarray(graph.neighbour_indices)
    capped = 0
    for i in range(n_agents):
        distances = np.linalg.norm(agents[:, :2] - agents[i, :2], axis=1)
        in_range = [j for j in np.argsort(distances) if j != i and distances[j] < radius]
        capped += len(in_range) > k
        expected = in_range[:k]
        mask = neighbour_mask[i]
        assert sorted(neighbour_indices[i][mask]) == sorted(expected)
        np.testing.assert_array_equal(neighbour_indices[i][~mask], i)
    assert capped > 0 or n_agents <= k
    features = np.asarray(graph.neighbour_features)
    expected_features = embedding[neighbour_indices] - embedding[:, None, :]
    np.testing.assert_allclose(features[neighbour_mask], expected_features[neighbour_mask],
                               atol=1e-6)
    np.testing.assert_array_equal(features[~neighbour_mask], 0.0)

    goal_embedding = np.zeros((n_agents, edge_dim))
    goal_embedding[:, :2] = np.asarray(state.goals)
    np.testing.assert_allclose(graph.goal_features, goal_embedding - embedding, atol=1e-6)

    scan = lidar_scan(state.agents[:, :2], state.obstacles, params.n_rays, radius)
    lidar_mask = np.asarray(scan.distances) < radius
    np.testing.assert_array_equal(graph.lidar_mask, lidar_mask)
    hit_embedding = np.zeros((n_agents, params.n_rays, edge_dim))
    hit_embedding[..., :2] = np.asarray(scan.hit_points)
    expected_lidar = np.where(lidar_mask[..., None], hit_embedding - embedding[:, None], 0.0)
    np.testing.assert_allclose(graph.lidar_features, expected_lidar, atol=1e-6)

    slot_types = np.argmax(np.asarray(graph.sender_types), axis=-1)
    np.testing.assert_array_equal(
        slot_types, np.broadcast_to([AGENT] * k + [GOAL] + [LIDAR_HIT] * params.n_rays,
                                    (n_agents, n_slots)))
    assert graph.edge_mask[:, k].all()


@pytest.mark.slow
def test_graph_features_are_differentiable_in_agent_states():
    env = get_env("dubins")
    params = dataclasses.replace(env.params, max_neighbours=4)
    with jax.enable_x64(True):
        state = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64),
                             random_state("dubins", 5, 10, 1.5))
        weights = np.random.default_rng(1).normal(size=(10, 4 + 1 + params.n_rays, 4))

        @jax.jit
        def objective(agents):
            return jnp.sum(weights * env.graph(state._replace(agents=agents), params).edge_features)

        grad = np.asarray(jax.grad(objective)(state.agents))
        eps = 1e-6
        agents = np.asarray(state.agents)
        for index in [(0, 0), (3, 1), (7, 2), (9, 3)]:
            bump = np.zeros_like(agents)
            bump[index] = eps
            difference = (objective(agents + bump) - objective(agents - bump)) / (2 * eps)
            np.testing.assert_allclose(grad[index], float(difference), rtol=1e-5, atol=1e-6)
        assert jax.jit(env.graph)(state, params).lidar_mask.any()
    assert np.isfinite(grad).all()


def test_a_scene_without_obstacles_has_no_lidar_slots_and_the_same_gnn_output():
    from mastl_cli.nn.gnn import GnnConfig, apply_gnn, init_gnn

    env = get_env("dubins")
    params = env.params
    state = random_state("dubins", 2, 12, 1.5)
    bare = state._replace(obstacles=jax.tree.map(lambda x: x[:0], state.obstacles))
    # one obstacle far outside everyone's sensing radius: n_rays slots, all masked
    far = jax.tree.map(lambda x: x[:1], state.obstacles)
    far = far._replace(centers=far.centers + 50.0)
    graph_bare = env.graph(bare, params)
    graph_far = env.graph(state._replace(obstacles=far), params)
    k = params.max_neighbours
    assert graph_bare.edge_features.shape[1] == k + 1
    assert graph_far.edge_features.shape[1] == k + 1 + params.n_rays
    assert not graph_far.lidar_mask.any()
    weights = init_gnn(jax.random.PRNGKey(0), 4, GnnConfig(width=16, layers=2))
    np.testing.assert_allclose(apply_gnn(weights, graph_bare), apply_gnn(weights, graph_far),
                               rtol=1e-6, atol=1e-6)
