"""LiDAR, obstacle distances and the safety helpers against brute-force NumPy versions."""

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
    lidar_scan,
    min_agent_distance,
    min_obstacle_distance,
    sample_obstacles,
    signed_distance_to_obstacles,
)
from mastl_cli.envs.geometry import dot, squared_norm
from mastl_cli.envs.obstacles import signed_distance_to_listed


def numpy_corners(center, half_size, angle):
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * half_size
    return center + local @ rotation.T


def brute_force_lidar(position, obstacles, n_rays, max_range):
    distances = []
    for k in range(n_rays):
        angle = 2 * math.pi * k / n_rays
        direction = np.array([math.cos(angle), math.sin(angle)])
        best = max_range
        for center, half_size, rect_angle in zip(*map(np.asarray, obstacles)):
            corners = numpy_corners(center, half_size, rect_angle)
            for a, b in zip(corners, np.roll(corners, -1, axis=0)):
                matrix = np.column_stack([direction, a - b])
                if abs(np.linalg.det(matrix)) < 1e-12:
                    continue
                t, s = np.linalg.solve(matrix, a - position)
                if t >= 0 and 0 <= s <= 1:
                    best = min(best, t)
        distances.append(best)
    return np.array(distances)


def brute_force_signed_distance(point, center, half_size, angle):
    corners = numpy_corners(center, half_size, angle)
    edge_distances = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0)):
        s = np.clip(np.dot(point - a, b - a) / np.dot(b - a, b - a), 0, 1)
        edge_distances.append(np.linalg.norm(point - (a + s * (b - a))))
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    local = rotation.T @ (point - center)
    inside = np.all(np.abs(local) <= half_size)
    return -min(edge_distances) if inside else min(edge_distances)


def random_scene(seed, n_agents, n_obstacles, area_size=2.0):
    obstacle_key, agent_key = jax.random.split(jax.random.PRNGKey(seed))
    obstacles = sample_obstacles(obstacle_key, n_obstacles, area_size, (0.1, 0.6))
    positions = jax.random.uniform(agent_key, (n_agents, 2), minval=0.0, maxval=area_size)
    return positions, obstacles


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lidar_matches_brute_force_ray_caster(seed):
    n_rays, max_range = 32, 0.5
    positions, obstacles = random_scene(seed, n_agents=12, n_obstacles=8)
    scan = jax.jit(lidar_scan, static_argnums=(2, 3))(positions, obstacles, n_rays, max_range)
    expected = np.stack([brute_force_lidar(np.asarray(p), obstacles, n_rays, max_range)
                         for p in positions])
    np.testing.assert_allclose(scan.distances, expected, atol=1e-5)
    assert np.sum(expected < max_range) > 20  # the scene really has hits to get right
    angles = 2 * np.pi * np.arange(n_rays) / n_rays
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    np.testing.assert_allclose(
        scan.hit_points,
        np.asarray(positions)[:, None, :] + expected[..., None] * directions[None], atol=1e-5)


def test_lidar_without_obstacles_reports_max_range():
    positions, obstacles = random_scene(0, n_agents=3, n_obstacles=0)
    scan = lidar_scan(positions, obstacles, 16, 0.5)
    np.testing.assert_array_equal(scan.distances, np.full((3, 16), 0.5))


@pytest.mark.slow
def test_signed_distance_matches_brute_force_inside_and_outside():
    points, obstacles = random_scene(3, n_agents=200, n_obstacles=4)
    distances = np.asarray(signed_distance_to_obstacles(points, obstacles))
    expected = np.array([[brute_force_signed_distance(np.asarray(p), *map(np.asarray, rect))
                          for rect in zip(*obstacles)] for p in points])
    np.testing.assert_allclose(distances, expected, atol=1e-5)
    assert np.any(expected < 0)


def test_distance_to_listed_obstacles_equals_the_full_table_gathered():
    points, obstacles = random_scene(4, n_agents=60, n_obstacles=12)
    agent_points = points.reshape(6, 10, 2)  # six agents, ten points each
    indices = jax.random.randint(jax.random.PRNGKey(5), (6, 5), 0, 12)
    listed = np.asarray(signed_distance_to_listed(agent_points, obstacles, indices))
    full = np.asarray(signed_distance_to_obstacles(points, obstacles)).reshape(6, 10, 12)
    np.testing.assert_array_equal(listed, np.take_along_axis(full, np.asarray(indices)[:, None],
                                                             axis=2))
    gradient = jax.grad(lambda p: signed_distance_to_listed(p, obstacles, indices).sum())(
        agent_points)
    assert np.all(np.isfinite(gradient))


@pytest.mark.slow
def test_safety_helpers_flag_collisions_and_obstacle_contact():
    params = SingleIntegratorParams()  # agent radius 0.05
    obstacles = Obstacles(centers=jnp.array([[2.0, 2.0]]), half_sizes=jnp.array([[0.5, 0.25]]),
                          angles=jnp.array([math.pi / 2]))  # rotated: spans x 1.75..2.25
    agents = jnp.array([[0.0, 0.0], [0.09, 0.0], [1.0, 0.0], [1.72, 2.0], [1.6, 2.6],
                        [2.0, 2.2]])
    state = EnvState(agents=agents, goals=agents, obstacles=obstacles)
    np.testing.assert_allclose(min_agent_distance(state, params)[:3], [0.09, 0.09, np.inf],
                               atol=1e-6)  # the third's nearest is 0.91 away, beyond sensing
    np.testing.assert_allclose(min_obstacle_distance(state)[3:],
                               [0.03, math.hypot(0.15, 0.1), -0.25], atol=1e-6)
    np.testing.assert_array_equal(is_unsafe(state, params),
                                  [True, True, False, True, False, True])
    alone = EnvState(agents[:1], agents[:1], Obstacles(*(x[:0] for x in obstacles)))
    assert np.isinf(min_agent_distance(alone, params)).all()
    assert np.isinf(min_obstacle_distance(alone)).all()


@pytest.mark.parametrize("dim", [2, 3])
def test_squared_norm_and_dot_match_numpy(dim):
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 5, 7, dim)).astype(np.float32)
    np.testing.assert_allclose(squared_norm(jnp.asarray(a)), np.sum(a * a, axis=-1), rtol=1e-6)
    np.testing.assert_allclose(dot(jnp.asarray(a), jnp.asarray(b)), np.sum(a * b, axis=-1),
                               rtol=1e-5, atol=1e-6)
    jitted = jax.jit(squared_norm)(jnp.asarray(a))
    np.testing.assert_allclose(jitted, np.sum(a * a, axis=-1), rtol=1e-6)
