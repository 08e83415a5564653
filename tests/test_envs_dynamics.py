"""Env dynamics: hand-computed Euler steps, gradients, jit/vmap, registry and params errors."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.envs import EnvConfigError, EnvState, Obstacles, SingleIntegratorParams, get_env
from mastl_cli.errors import MastlError

DT = 0.03


def step_agents(name, agents, actions):
    env = get_env(name)
    no_obstacles = Obstacles(jnp.zeros((0, 2)), jnp.zeros((0, 2)), jnp.zeros((0,)))
    state = EnvState(agents=jnp.asarray(agents, dtype=jnp.float32),
                     goals=jnp.zeros((len(agents), 2)), obstacles=no_obstacles)
    return np.asarray(env.step(state, jnp.asarray(actions, dtype=jnp.float32), env.params).agents)


def test_single_integrator_step_clips_velocity_to_unit_box():
    agents = [[0.1, 0.2], [1.0, 1.0]]
    actions = [[0.5, 2.0], [-3.0, -0.25]]
    expected = [[0.1 + DT * 0.5, 0.2 + DT * 1.0], [1.0 - DT * 1.0, 1.0 - DT * 0.25]]
    np.testing.assert_allclose(step_agents("si", agents, actions), expected, rtol=1e-6)


def test_double_integrator_step_divides_clipped_force_by_mass_and_clips_velocity():
    agents = [[1.0, 2.0, 0.3, -0.45]]
    actions = [[0.5, -2.0]]  # force -2 is clipped to -1; acceleration = force / 0.1
    next_vx = 0.3 + DT * 5.0
    next_vy = max(-0.45 + DT * -10.0, -0.5)
    expected = [[1.0 + DT * 0.3, 2.0 + DT * -0.45, next_vx, next_vy]]
    np.testing.assert_allclose(step_agents("di", agents, actions), expected, rtol=1e-6)
    assert next_vy == -0.5


def test_dubins_step_scales_turn_control_and_clips_speed():
    agents = [[1.0, 2.0, 0.5, 0.78], [0.0, 0.0, -1.0, -0.1]]
    actions = [[0.1, 4.0], [-5.0, -1.0]]  # 4.0 and -5.0 are clipped to +-3
    expected = [
        [1.0 + DT * 0.78 * math.cos(0.5), 2.0 + DT * 0.78 * math.sin(0.5), 0.5 + DT * 20 * 0.1,
         0.8],
        [DT * -0.1 * math.cos(-1.0), DT * -0.1 * math.sin(-1.0), -1.0 + DT * 20 * -3.0,
         -0.1 + DT * -1.0],
    ]
    np.testing.assert_allclose(step_agents("dubins", agents, actions), expected, rtol=1e-6,
                               atol=1e-7)


GRADIENT_POINTS = {
    # One agent well inside every limit, one with saturated actions (gradient 0 there).
    "si": ([[0.3, 0.7], [1.0, 2.0]], [[0.4, -0.6], [1.5, -2.0]]),
    "di": ([[0.3, 0.7, 0.1, -0.2], [1.0, 2.0, 0.1, 0.3]], [[0.4, -0.6], [1.5, -2.0]]),
    "dubins": ([[0.3, 0.7, 0.4, 0.5], [1.0, 2.0, -2.0, -0.3]], [[0.4, -0.6], [4.0, -3.5]]),
}


def central_difference(f, x, eps=1e-6):
    grad = np.zeros_like(x)
    for index in np.ndindex(x.shape):
        bump = np.zeros_like(x)
        bump[index] = eps
        grad[index] = (f(x + bump) - f(x - bump)) / (2 * eps)
    return grad


@pytest.mark.parametrize("name", ["si", "di", "dubins"])
def test_step_gradients_match_finite_differences(name):
    env = get_env(name)
    with jax.enable_x64(True):
        agents, actions = (np.array(a, dtype=np.float64) for a in GRADIENT_POINTS[name])
        weights = np.random.default_rng(0).normal(size=agents.shape)

        def objective(agents, actions):
            return jnp.sum(weights * env.dynamics(agents, actions, env.params))

        grad_agents, grad_actions = map(np.asarray,
                                        jax.grad(objective, argnums=(0, 1))(agents, actions))
        fd_agents = central_difference(lambda a: float(objective(a, actions)), agents)
        fd_actions = central_difference(lambda u: float(objective(agents, u)), actions)
    np.testing.assert_allclose(grad_agents, fd_agents, atol=1e-6)
    np.testing.assert_allclose(grad_actions, fd_actions, atol=1e-6)
    assert np.all(grad_actions[0] != 0)
    np.testing.assert_array_equal(grad_actions[1], 0.0)


@pytest.mark.parametrize("name", ["si", "di", "dubins"])
@pytest.mark.slow
def test_reset_and_step_jit_and_vmap_over_seeds(name):
    env = get_env(name)
    params = dataclasses.replace(env.params, n_obstacles=8)
    keys = jax.random.split(jax.random.PRNGKey(7), 3)
    reset = jax.jit(env.reset, static_argnames="n_agents")
    states = jax.jit(jax.vmap(lambda key: reset(key, params, 8)))(keys)
    assert states.agents.shape == (3, 8, env.state_dim)
    assert states.goals.shape == (3, 8, 2)
    assert states.obstacles.centers.shape == (3, 8, 2)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (3, 8, env.action_dim), minval=-1,
                                 maxval=1)
    step = jax.jit(env.step)
    stepped = jax.jit(jax.vmap(lambda s, a: step(s, a, params)))(states, actions)
    for seed in range(3):
        single = reset(keys[seed], params, 8)
        np.testing.assert_allclose(states.agents[seed], single.agents, atol=1e-6)
        np.testing.assert_allclose(states.goals[seed], single.goals, atol=1e-6)
        np.testing.assert_allclose(stepped.agents[seed], step(single, actions[seed], params).agents,
                                   atol=1e-6)
    assert not np.allclose(states.agents[0], states.agents[1])


def test_unknown_env_name_is_a_mastl_error():
    with pytest.raises(EnvConfigError) as raised:
        get_env("foo")
    assert isinstance(raised.value, MastlError)
    assert str(raised.value) == "unknown env 'foo'; choose one of si, di, dubins"


def test_invalid_params_are_rejected():
    with pytest.raises(EnvConfigError, match="area_size"):
        SingleIntegratorParams(area_size=0.0)
    with pytest.raises(EnvConfigError, match="obstacle_side_range"):
        SingleIntegratorParams(obstacle_side_range=(0.5, 0.1))
