"""The nominal goal-reaching controllers: values, no NaN at the goal, closed-loop convergence."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.envs import EnvState, Obstacles, get_env

NO_OBSTACLES = Obstacles(jnp.zeros((0, 2)), jnp.zeros((0, 2)), jnp.zeros((0,)))


def u_ref(name, agents, goals):
    env = get_env(name)
    state = EnvState(jnp.asarray(agents, jnp.float32), jnp.asarray(goals, jnp.float32),
                     NO_OBSTACLES)
    return np.asarray(env.u_ref(state, env.params))


def test_single_integrator_lqr_caps_error_norm():
    actions = u_ref("si", [[3.0, 4.0], [1.1, 0.9]], [[0.0, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(actions, [[-1.3845 * 0.3, -1.3845 * 0.4],
                                         [-1.3845 * 0.1, 1.3845 * 0.1]], rtol=1e-5)


def test_double_integrator_lqr_caps_position_error_and_damps_velocity():
    actions = u_ref("di", [[0.0, 0.5, 0.2, -0.1], [1.0, 1.0, 0.0, 0.0]],
                    [[0.0, 0.0], [4.0, 5.0]])
    np.testing.assert_allclose(
        actions[0], [-(1.706 * 0.2), -(1.585 * 0.5 + 1.706 * -0.1)], rtol=1e-5)
    np.testing.assert_allclose(actions[1], [1.585 * 0.3, 1.585 * 0.4], rtol=1e-5)


def test_dubins_reference_turns_toward_goal_and_speeds_up():
    actions = u_ref("dubins", [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.5]],
                    [[0.0, 1.0], [-1.0, 0.0]])
    assert actions[0, 0] > 0  # goal to the left: turn counter-clockwise
    assert actions[1, 1] < 0  # goal straight behind: brake / reverse
    assert np.all(np.abs(actions) <= 3.0)


@pytest.mark.parametrize("name", ["si", "di", "dubins"])
def test_no_nan_in_value_or_gradient_on_the_goal(name):
    env = get_env(name)
    goals = jnp.array([[1.0, 2.0], [0.5, 0.5]])
    agents = jnp.zeros((2, env.state_dim)).at[:, :2].set(goals).at[1, 2:].set(0.3)

    def total_action(agents, goals):
        return jnp.sum(env.u_ref(EnvState(agents, goals, NO_OBSTACLES), env.params))

    value = total_action(agents, goals)
    grads = jax.grad(total_action, argnums=(0, 1))(agents, goals)
    assert np.isfinite(value)
    assert all(np.isfinite(g).all() for g in grads)
    np.testing.assert_allclose(env.u_ref(EnvState(agents, goals, NO_OBSTACLES), env.params)[0],
                               0.0, atol=1e-7)


@pytest.mark.parametrize("name", ["si", "di", "dubins"])
def test_reference_controller_reaches_goals_in_closed_loop(name):
    env = get_env(name)
    params = env.params
    state = env.reset(jax.random.PRNGKey(3), params, 8)
    if name == "dubins":
        headings = jax.random.uniform(jax.random.PRNGKey(4), (8,), minval=-np.pi, maxval=np.pi)
        state = state._replace(agents=state.agents.at[:, 2].set(headings))

    def closed_loop_step(state, _):
        actions = env.u_ref(state, params)
        within_limits = jnp.all(env.clip_action(actions, params) == actions)
        return env.step(state, actions, params), within_limits

    final, within_limits = jax.jit(
        lambda s: jax.lax.scan(closed_loop_step, s, None, length=600))(state)
    assert within_limits.all()
    distances = np.linalg.norm(np.asarray(final.agents[:, :2] - final.goals), axis=1)
    assert distances.max() < 0.05
    assert np.linalg.norm(np.asarray(state.agents[:, :2] - state.goals), axis=1).max() > 1.0
