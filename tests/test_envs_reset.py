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


def test_goals_in_regions_fill_the_four_boxes_alike_and_stay_apart():
    from mastl_cli.envs.world import GOAL_REGION_CENTRES, GOAL_REGION_SIDE

    env = get_env("di")
    params = env.params
    n_agents = params.max_agents_in_regions  # the fullest team it accepts
    separation = 4 * params.agent_radius
    states = jax.jit(jax.vmap(lambda key: env.reset(key, params, n_agents, goals="regions")))(
        jax.random.split(jax.random.PRNGKey(0), 8))
    goals = np.asarray(states.goals)
    centres = np.asarray(GOAL_REGION_CENTRES)
    offsets = np.abs(goals[:, :, None, :] - centres)  # [episode, agent, box, 2]
    inside = np.all(offsets <= GOAL_REGION_SIDE / 2, axis=-1)
    assert np.all(inside.sum(axis=-1) == 1)  # in exactly one box: the boxes do not overlap
    counts = inside.sum(axis=(0, 1))
    assert counts.sum() == 8 * n_agents and counts.min() > 0.2 * counts.sum()
    for episode in goals:
        gaps = np.linalg.norm(episode[:, None] - episode[None], axis=-1)
        assert gaps[~np.eye(n_agents, dtype=bool)].min() >= separation
    starts = np.asarray(states.agents[..., :2])
    assert np.all((starts >= 0) & (starts <= params.area_size))


def test_random_goals_are_the_default_and_bad_modes_are_refused():
    env = get_env("si")
    key = jax.random.PRNGKey(5)
    default, random = env.reset(key, env.params, 6), env.reset(key, env.params, 6, goals="random")
    np.testing.assert_array_equal(default.goals, random.goals)
    with pytest.raises(EnvConfigError, match="regions"):
        env.reset(key, env.params, 6, goals="boxes")
    with pytest.raises(EnvConfigError, match="goals in regions"):
        env.reset(key, env.params, env.params.max_agents_in_regions + 1, goals="regions")
