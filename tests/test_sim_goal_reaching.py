"""The controller test's measures against a step-by-step NumPy account of the same run."""

import dataclasses

import jax
import numpy as np
import pytest

from mastl_cli.envs import get_env
from mastl_cli.sim.goal_reaching import GoalReachingConfig, goal_reaching


@pytest.mark.parametrize("env_name", ["si", "dubins"])
def test_rates_match_a_numpy_account_of_the_run(env_name):
    env = get_env(env_name)
    params = dataclasses.replace(env.params, area_size=1.6, n_obstacles=0)
    config = GoalReachingConfig(max_steps=70, chunk=32, goals="random")
    seeds = [0, 1]
    moving = np.array([1.0, 0.0, 1.0, 1.0, 0.0, 1.0])[:, None]  # two agents never move

    def controller(weights, state, params):
        return env.u_ref(state, params) * moving

    result = goal_reaching(env, params, 6, seeds, controller, None, config)

    stalled = away = 0
    closest, reached, unsafe, final_gaps = [], [], [], []
    step = jax.jit(lambda state: env.step(state, controller(None, state, params), params))
    for seed in seeds:
        state = env.reset(jax.random.PRNGKey(seed), params, 6)
        nearest = np.full(6, np.inf)
        ever = np.zeros(6, bool)
        touched = np.zeros(6, bool)
        for done in range(config.max_steps + 1):
            positions = np.asarray(state.agents[:, :2])
            gaps = np.linalg.norm(positions - np.asarray(state.goals), axis=-1)
            at_goal = gaps < config.goal_tolerance
            pairwise = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
            np.fill_diagonal(pairwise, np.inf)
            seen = np.where(pairwise < params.sensing_radius, pairwise, np.inf).min(axis=1)
            nearest = np.minimum(nearest, seen)
            ever |= at_goal
            touched |= pairwise.min(axis=1) < 2 * params.agent_radius
            if done == config.max_steps:
                break
            moved = step(state)
            speed = np.linalg.norm(np.asarray(moved.agents[:, :2]) - positions, axis=-1) / params.dt
            stalled += int(np.sum(~at_goal & (speed < 0.01 * params.max_speed)))
            away += int(np.sum(~at_goal))
            state = moved
        closest.append(nearest)
        reached.append(ever)
        unsafe.append(touched)
        final_gaps.append(gaps)
    rates = result.rates()
    finished = np.array(final_gaps) < config.goal_tolerance
    safe = ~np.array(unsafe)
    assert rates["finish_rate"] == pytest.approx(finished.mean())
    assert rates["safety_rate"] == pytest.approx(safe.mean())
    assert rates["success_rate"] == pytest.approx((safe & finished).mean())
    assert rates["finish_ever_rate"] == pytest.approx(np.array(reached).mean())
    assert 0 < stalled < away and rates["deadlock_rate"] == pytest.approx(stalled / away)
    assert rates["min_distance_p5"] == pytest.approx(np.percentile(np.array(closest), 5),
                                                     rel=1e-5)


def test_binned_obstacles_give_the_same_run(monkeypatch):
    """With 64 obstacles the run bins them (envs.obstacle_grid); with the threshold raised it
    tests every obstacle: a controller that reads LiDAR must do the same in both."""
    from mastl_cli.control.cbf_qp import CbfQpController
    from mastl_cli.envs import obstacle_grid

    env = get_env("si")
    params = dataclasses.replace(env.params, area_size=6.0, n_obstacles=64)
    config = GoalReachingConfig(max_steps=60, chunk=30)
    controller = CbfQpController(env)
    binned = goal_reaching(env, params, 8, [0, 1], controller, None, config)
    monkeypatch.setattr(obstacle_grid, "GRID_MIN_OBSTACLES", 10**9)
    dense = goal_reaching(env, params, 8, [0, 1], controller, None, config)
    for name in ("safe", "finished", "finished_ever", "stalled_steps", "away_steps"):
        np.testing.assert_array_equal(getattr(binned, name), getattr(dense, name), name)
    np.testing.assert_allclose(binned.closest, dense.closest, atol=1e-5)


def test_default_episode_length_fits_the_world():
    from mastl_cli.sim.goal_reaching import default_max_steps

    env = get_env("dubins")  # max_speed 0.8, dt 0.03
    assert default_max_steps(env.params) == 1024  # area 4: the paper's test length
    large = dataclasses.replace(env.params, area_size=32.0)
    crossing = 32.0 * np.sqrt(2.0) / (0.8 * 0.03)  # the diagonal at top speed, in steps
    assert default_max_steps(large) == int(np.ceil(2 * crossing))
    # goals in the regions reach below the origin: the box grows to [-0.5, 32]
    assert default_max_steps(large, "regions") == int(np.ceil(2 * crossing * 32.5 / 32.0))
