"""The dense and cell-list neighbour searches, and the safety distances built on them, against
a brute-force search in NumPy."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.envs import (
    EnvState,
    Obstacles,
    SingleIntegratorParams,
    is_unsafe,
    min_agent_distance,
)
from mastl_cli.envs import neighbours as neighbours_module
from mastl_cli.envs.neighbours import (
    nearest_neighbours,
    nearest_neighbours_cell_list,
    nearest_neighbours_dense,
)

RADIUS, K = 0.5, 8


def dense(positions, area_size=None):  # takes area_size like cell_list, but needs no grid
    return jax.jit(nearest_neighbours_dense, static_argnums=(1, 2))(positions, RADIUS, K)


def cell_list(positions, area_size, cell_capacity=32):
    search = jax.jit(nearest_neighbours_cell_list, static_argnums=(1, 2, 3, 4))
    return search(positions, RADIUS, K, area_size, cell_capacity)


SEARCHES = [dense, cell_list]


def brute_force_distances(positions):
    points = np.asarray(positions, dtype=np.float64)
    distances = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    np.fill_diagonal(distances, np.inf)
    return distances


def assert_exact(positions, found, radius=RADIUS, k=K):
    """Slots hold the k smallest in-range distances, nearest first, each that of its index;
    comparing distances rather than indices accepts any order among ties."""
    distances = brute_force_distances(positions)
    indices, found_distances, mask = (np.asarray(x) for x in found)
    assert indices.shape == found_distances.shape == mask.shape == (len(distances), k)
    assert indices.dtype == np.int32
    for agent, row in enumerate(distances):
        expected = np.sort(row[row < radius])[:k]
        n_found = len(expected)
        np.testing.assert_array_equal(mask[agent], np.arange(k) < n_found)
        np.testing.assert_allclose(found_distances[agent, :n_found], expected, atol=1e-5)
        np.testing.assert_allclose(row[indices[agent, :n_found]],
                                   found_distances[agent, :n_found], atol=1e-5)
        assert len(set(indices[agent, :n_found])) == n_found
        np.testing.assert_array_equal(indices[agent, n_found:], agent)
        assert np.isinf(found_distances[agent, n_found:]).all()


def uniform(seed, n_agents, low, high):
    return jax.random.uniform(jax.random.PRNGKey(seed), (n_agents, 2), minval=low, maxval=high)


def packed_crowd(center, rows=5, columns=6, gap=0.1):
    """Agents of radius gap / 2 touching in a lattice: a crowd at a goal."""
    grid = np.stack(np.meshgrid(np.arange(columns), np.arange(rows)), axis=-1).reshape(-1, 2)
    return np.asarray(center) + gap * (grid - grid.mean(axis=0))


def full_cells(seed, cells_per_side, cell_side, per_cell):
    """Exactly `per_cell` agents strictly inside every cell of the grid."""
    rng = np.random.default_rng(seed)
    corners = np.stack(np.meshgrid(np.arange(cells_per_side), np.arange(cells_per_side)),
                       axis=-1).reshape(-1, 1, 2) * cell_side
    offsets = rng.uniform(0.01, 0.99, size=(len(corners), per_cell, 2)) * cell_side
    return jnp.asarray((corners + offsets).reshape(-1, 2), dtype=jnp.float32)


@pytest.mark.parametrize("search", SEARCHES)
def test_uniform_scene(search):
    positions = uniform(0, 400, 0.0, 7.0)  # about 6 agents within the radius of each
    found = search(positions, area_size=7.0)
    assert_exact(positions, found)
    assert found.mask.all(axis=1).any()  # some agents have more than K in range


@pytest.mark.parametrize("search", SEARCHES)
def test_crowds_at_goals_among_agents_outside_the_area(search):
    crowds = [packed_crowd(center) for center in [(2.0, 2.0), (0.0, 9.75), (5.27, 5.5)]]
    strays = uniform(1, 300, -1.5, 11.5)
    positions = jnp.concatenate([strays, jnp.asarray(np.concatenate(crowds), jnp.float32)])
    assert_exact(positions, search(positions, area_size=10.0))


@pytest.mark.parametrize("search", SEARCHES)
@pytest.mark.parametrize("n_agents", [1, 2, 5])
def test_teams_smaller_than_k(search, n_agents):
    positions = uniform(n_agents, n_agents, 0.0, 0.6)
    found = search(positions, area_size=4.0)
    assert_exact(positions, found)
    assert not found.mask[:, n_agents - 1:].any()


@pytest.mark.parametrize("search", SEARCHES)
def test_ties_on_a_lattice(search):
    # Multiples of 1/4 are exact in binary: equal distances are exactly equal, and lattice
    # points exactly RADIUS apart are out of range (the radius is exclusive).
    lattice = np.stack(np.meshgrid(np.arange(20), np.arange(20)), axis=-1).reshape(-1, 2)
    positions = jnp.asarray(lattice * 0.25, jnp.float32)
    found = search(positions, area_size=5.0)
    assert_exact(positions, found)
    interior = (lattice >= 1).all(axis=1) & (lattice <= 18).all(axis=1)
    np.testing.assert_allclose(np.asarray(found.distances)[interior],
                               np.broadcast_to([0.25] * 4 + [math.sqrt(0.125)] * 4,
                                               (interior.sum(), K)), rtol=1e-6)


def test_cell_list_is_exact_with_every_cell_at_capacity():
    capacity = 4
    positions = full_cells(2, cells_per_side=11, cell_side=6.0 / 11, per_cell=capacity)
    assert_exact(positions, cell_list(positions, area_size=6.0, cell_capacity=capacity))


def test_cell_list_over_capacity_drops_candidates_but_returns_true_neighbours():
    positions = full_cells(3, cells_per_side=11, cell_side=6.0 / 11, per_cell=4)
    found = cell_list(positions, area_size=6.0, cell_capacity=1)
    with pytest.raises(AssertionError):
        assert_exact(positions, found)
    distances = brute_force_distances(positions)
    indices, found_distances, mask = (np.asarray(x) for x in found)
    rows = np.arange(len(positions))[:, None]
    np.testing.assert_allclose(distances[rows, indices][mask], found_distances[mask], atol=1e-5)
    assert (found_distances[mask] < RADIUS).all()
    assert (found_distances[:, 1:] >= found_distances[:, :-1]).all()


def test_cell_list_equals_dense_search():
    positions = uniform(4, 600, -0.5, 9.5)
    from_cells, from_pairs = cell_list(positions, area_size=9.0), dense(positions)
    np.testing.assert_array_equal(from_cells.indices, from_pairs.indices)
    np.testing.assert_array_equal(from_cells.mask, from_pairs.mask)
    np.testing.assert_allclose(from_cells.distances, from_pairs.distances, rtol=1e-6)


@pytest.mark.parametrize("cell_radius", [0.7, 1.3])
def test_cells_wider_than_the_radius_find_the_same_neighbours(cell_radius):
    # the graph, the safety check and the detour search on one grid (cell_radius) and mask
    # at their own radius: each must still be exact
    positions = uniform(6, 600, -0.5, 9.5)
    search = jax.jit(nearest_neighbours_cell_list, static_argnums=(1, 2, 3, 4, 5))
    from_cells = search(positions, RADIUS, K, 9.0, 32, cell_radius)
    from_pairs = dense(positions)
    np.testing.assert_array_equal(from_cells.indices, from_pairs.indices)
    np.testing.assert_array_equal(from_cells.mask, from_pairs.mask)
    np.testing.assert_allclose(from_cells.distances, from_pairs.distances, rtol=1e-6)
    assert_exact(positions, search(positions, 0.9, K, 9.0, 32, cell_radius), radius=0.9)


def test_large_sparse_teams_use_the_cell_list(monkeypatch):
    calls = []

    def spy(*args):
        calls.append(args[0].shape[0])
        return nearest_neighbours_cell_list(*args)

    monkeypatch.setattr(neighbours_module, "nearest_neighbours_cell_list", spy)
    for n_agents, area_size in [(100, 7.0), (400, 7.0), (400, 1.0)]:
        positions = uniform(5, n_agents, 0.0, area_size)
        search = jax.jit(nearest_neighbours, static_argnums=(1, 2, 3))
        assert_exact(positions, search(positions, RADIUS, K, area_size))
    assert calls == [400]  # 100 agents are too few; 400 in 1 x 1 would overfill its one cell


def test_jit_and_vmap_over_seeds():
    seeds = jax.random.split(jax.random.PRNGKey(6), 3)
    batch = jax.vmap(lambda key: jax.random.uniform(key, (320, 2), maxval=8.0))(seeds)
    for search in [lambda p: nearest_neighbours(p, RADIUS, K, 8.0),
                   lambda p: nearest_neighbours_dense(p, RADIUS, K)]:
        found = jax.jit(jax.vmap(search))(batch)
        for seed, positions in enumerate(batch):
            assert_exact(positions, jax.tree.map(lambda x: x[seed], found))


def test_distance_gradients_are_exact_and_finite_for_coincident_agents():
    positions = uniform(7, 30, 0.0, 1.5)
    positions = positions.at[1].set(positions[0])

    def total_distance(search, points):
        found = search(points, area_size=1.5)
        return jnp.sum(jnp.where(found.mask, found.distances, 0.0))

    indices, distances, mask = (np.asarray(x) for x in dense(positions))
    points = np.asarray(positions, dtype=np.float64)
    expected = np.zeros_like(points)
    for agent, slot in zip(*np.nonzero(mask & (distances > 0))):
        other = indices[agent, slot]
        direction = (points[agent] - points[other]) / distances[agent, slot]
        expected[agent] += direction
        expected[other] -= direction
    for search in SEARCHES:
        grad = jax.grad(lambda p: total_distance(search, p))(positions)
        np.testing.assert_allclose(grad, expected, atol=1e-4)


def test_safety_distances_for_a_large_team():
    params = SingleIntegratorParams(area_size=7.0)
    positions = np.array(uniform(8, 400, 0.0, 7.0))
    positions[1] = positions[0] + [0.06, 0.0]  # discs of radius 0.05 overlap
    positions[3] = positions[2] + [0.0, 0.12]  # and these nearly touch
    agents = jnp.asarray(positions, jnp.float32)
    no_obstacles = Obstacles(jnp.zeros((0, 2)), jnp.zeros((0, 2)), jnp.zeros(0))
    state = EnvState(agents=agents, goals=agents, obstacles=no_obstacles)
    nearest = brute_force_distances(agents).min(axis=1)
    within_sensing = np.where(nearest < params.sensing_radius, nearest, np.inf)
    np.testing.assert_allclose(jax.jit(min_agent_distance, static_argnums=1)(state, params),
                               within_sensing, rtol=1e-5)
    assert np.isinf(within_sensing).any()
    unsafe = np.asarray(jax.jit(is_unsafe, static_argnums=1)(state, params))
    np.testing.assert_array_equal(unsafe, nearest < 2 * params.agent_radius)
    assert unsafe[:2].all() and not unsafe[2:4].any()
