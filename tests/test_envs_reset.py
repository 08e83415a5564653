"""Start states and goals from reset: spread out, clear of obstacles, inside the area."""

import dataclasses
import math

import jax
import numpy as np
import pytest

from mastl_cli.envs import EnvConfigError, get_env


def brute_force_distance_to_rectangle(points, center, half_size, angle):
    """Unsigned distance from each point to the filled rectangle (0 inside)."""
    rotation = np.array([[math.cos(angle), math.sin(angle)], [-math.sin(angle), math.cos(angle)]])
    local = (points - center) @ rotation.T
    return np.linalg.norm(np.maximum(np.abs(local) - half_size, 0.0), axis=1)


@pytest.mark.parametrize("n_agents", [8, 32])
def test_starts_and_goals_are_spread_out_clear_of_obstacles_and_inside(n_agents):
    env = get_env("dubins")
    params = dataclasses.replace(env.params, n_obstacles=8)
    separation = 4 * params.agent_radius
    reset = jax.jit(env.reset, static_argnames="n_agents")
    for seed in range(4):
        state = reset(jax.random.PRNGKey(seed), params, n_agents)
        agents = np.asarray(state.agents)
        np.testing.assert_array_equal(agents[:, 2:], 0.0)  # at rest, heading 0
        obstacles = [np.asarray(x) for x in state.obstacles]
        assert obstacles[0].shape == (8, 2)
        half_sizes = obstacles[1]
        assert np.all((half_sizes >= 0.05) & (half_sizes <= 0.3))
        for points in (agents[:, :2], np.asarray(state.goals)):
            gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)
            assert gaps[~np.eye(n_agents, dtype=bool)].min() >= separation
            assert np.all((points >= 0) & (points <= params.area_size))
            for center, half_size, angle in zip(*obstacles):
                distances = brute_force_distance_to_rectangle(points, center, half_size, angle)
                assert distances.min() >= separation - 1e-6


def test_reset_uses_given_obstacles():
    env = get_env("si")
    params = dataclasses.replace(env.params, n_obstacles=8)
    obstacles = env.reset(jax.random.PRNGKey(0), params, 4).obstacles
    state = env.reset(jax.random.PRNGKey(1), params, 4, obstacles)
    np.testing.assert_array_equal(state.obstacles.centers, obstacles.centers)


def test_reset_rejects_teams_that_do_not_fit():
    env = get_env("si")
    with pytest.raises(EnvConfigError, match="area_size"):
        env.reset(jax.random.PRNGKey(0), env.params, env.params.max_agents + 1)
    with pytest.raises(EnvConfigError, match="n_agents"):
        env.reset(jax.random.PRNGKey(0), env.params, 0)
