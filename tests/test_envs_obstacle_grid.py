"""The obstacle grid: scans and distances equal the dense path's, crowded cells included."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.envs import (
    EnvState,
    Obstacles,
    attach_obstacle_grid,
    get_env,
    lidar_scan,
    min_obstacle_distance,
    sample_obstacles,
)
from mastl_cli.envs.obstacle_grid import (
    REACH_MARGIN,
    build_obstacle_grid,
    cell_counts,
    obstacles_in_reach,
)
from mastl_cli.envs.obstacles import obstacle_corners, signed_distance_to_obstacles
from tests.test_envs_geometry import brute_force_lidar

PARAMS = dataclasses.replace(get_env("si").params, area_size=6.0)
RAYS, RANGE = 16, PARAMS.sensing_radius


def _scene(seed, n_agents=40, n_obstacles=80, area=PARAMS.area_size, crowd=0):
    """Random obstacles (plus `crowd` small ones in a 0.3 m square inside one cell) and agents:
    a few outside the area, where positions count in the border cells, and 5 in that cell."""
    keys = jax.random.split(jax.random.PRNGKey(seed), 4)
    obstacles = sample_obstacles(keys[0], n_obstacles, area, (0.1, 0.6))
    if crowd:
        packed = sample_obstacles(keys[1], crowd, 0.3, (0.02, 0.08))
        packed = packed._replace(centers=packed.centers + 2.25)  # inside one cell
        obstacles = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), obstacles, packed)
    positions = jax.random.uniform(keys[2], (n_agents, 2), minval=-0.4, maxval=area + 0.4)
    positions = positions.at[:5].set(2.4 + 0.1 * jax.random.normal(keys[3], (5, 2)))
    agents = jnp.concatenate([positions, jnp.zeros((n_agents, 0))], axis=1)
    return EnvState(agents, positions, obstacles)


def _dense_and_grid(state):
    gridded = attach_obstacle_grid(state, PARAMS)
    assert gridded.obstacle_grid is not None
    scan = jax.jit(lidar_scan, static_argnums=(2, 3))
    dense = scan(state.agents, state.obstacles, RAYS, RANGE)
    fast = scan(state.agents, state.obstacles, RAYS, RANGE, gridded.obstacle_grid)
    return gridded, dense, fast


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_grid_scans_equal_the_dense_scans(seed):
    state = _scene(seed)
    gridded, dense, fast = _dense_and_grid(state)
    assert np.sum(np.asarray(dense.distances) < RANGE) > 100  # the scene has hits to get right
    np.testing.assert_allclose(fast.distances, dense.distances, rtol=0, atol=1e-6)
    np.testing.assert_allclose(fast.hit_points, dense.hit_points, rtol=0, atol=1e-6)
    # and the grid really narrows the search: far fewer listed than M per agent, and LiDAR's
    # own-cell table fewer than the 3 x 3 block
    grid = gridded.obstacle_grid
    assert grid.cell_obstacles.shape[-1] * 9 < state.obstacles.centers.shape[0]
    assert grid.reach_obstacles.shape[-1] < grid.cell_obstacles.shape[-1] * 9


def test_the_reach_table_lists_every_obstacle_within_its_reach():
    state = _scene(5)
    grid = attach_obstacle_grid(state, PARAMS).obstacle_grid
    indices, mask = obstacles_in_reach(grid, state.agents, state.obstacles.centers.shape[0])
    reach = RANGE + REACH_MARGIN  # the sensing radius and the detour's clearance
    near = np.asarray(signed_distance_to_obstacles(state.agents, state.obstacles)) <= reach
    listed = np.zeros_like(near)
    for agent in range(near.shape[0]):
        listed[agent, np.asarray(indices[agent])[np.asarray(mask[agent])]] = True
    assert near.sum() > 50 and np.all(listed[near])


def test_grid_distances_are_exact_within_a_cell_side():
    state = _scene(3)
    gridded = attach_obstacle_grid(state, PARAMS)
    dense = np.asarray(min_obstacle_distance(state))
    fast = np.asarray(jax.jit(min_obstacle_distance)(gridded))
    near = dense < float(gridded.obstacle_grid.cell_side)
    assert near.sum() > 20 and (~near).sum() > 0
    np.testing.assert_allclose(fast[near], dense[near], rtol=0, atol=1e-6)
    assert np.all(fast[~near] >= dense[~near] - 1e-6)  # a subset's minimum, never an underestimate


def test_crowded_cells_grow_the_capacity_and_stay_exact():
    state = _scene(4, n_obstacles=70, crowd=60)
    gridded, dense, fast = _dense_and_grid(state)
    counts = np.asarray(cell_counts(obstacle_corners(state.obstacles), PARAMS.area_size, RANGE))
    capacity = gridded.obstacle_grid.cell_obstacles.shape[-1]
    assert counts.max() >= 60 and capacity >= counts.max()
    assert not bool(gridded.obstacle_grid.overflow)
    np.testing.assert_allclose(fast.distances, dense.distances, rtol=0, atol=1e-6)
    crowded = np.asarray(state.agents[:5])  # agents inside the crowded cell, against NumPy loops
    expected = np.stack([brute_force_lidar(p, state.obstacles, RAYS, RANGE) for p in crowded])
    np.testing.assert_allclose(fast.distances[:5], expected, atol=1e-5)
    assert np.sum(expected < RANGE) > 10
    # a smaller capacity keeps the first sides of a full cell and says so
    small = build_obstacle_grid(obstacle_corners(state.obstacles), PARAMS.area_size, RANGE, 3,
                                8)
    assert bool(small.overflow)
    reach_counts = cell_counts(obstacle_corners(state.obstacles), PARAMS.area_size, RANGE,
                               RANGE + REACH_MARGIN)
    assert gridded.obstacle_grid.reach_obstacles.shape[-1] >= int(np.max(reach_counts))
    small_reach = build_obstacle_grid(obstacle_corners(state.obstacles), PARAMS.area_size, RANGE,
                                      3, capacity, 5, 8)
    assert bool(small_reach.overflow)


def test_a_batch_of_episodes_gets_one_grid_each_and_graphs_equal_the_dense_ones():
    env = get_env("dubins")
    params = dataclasses.replace(env.params, n_obstacles=64, area_size=8.0)
    states = jax.vmap(lambda key: env.reset(key, params, 24))(
        jax.random.split(jax.random.PRNGKey(0), 3))
    gridded = attach_obstacle_grid(states, params)
    assert gridded.obstacle_grid.cell_obstacles.shape[0] == 3
    graph = jax.jit(jax.vmap(lambda s: env.graph(s, params)))
    np.testing.assert_allclose(graph(gridded).edge_features, graph(states).edge_features,
                               rtol=0, atol=1e-5)


def test_few_obstacles_keep_the_dense_path():
    state = _scene(5, n_obstacles=8)
    assert attach_obstacle_grid(state, PARAMS).obstacle_grid is None
    empty = state._replace(obstacles=Obstacles(jnp.zeros((0, 2)), jnp.zeros((0, 2)),
                                               jnp.zeros((0,))))
    assert attach_obstacle_grid(empty, PARAMS).obstacle_grid is None
