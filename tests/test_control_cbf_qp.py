"""The CBF-QP controller in small closed-loop scenes on every env, against the nominal controller
that drives straight through them; plus action limits, jit/vmap and its settings."""

import dataclasses
import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.control import NominalController, get_controller
from mastl_cli.control.cbf_qp import CbfQpConfigError, CbfQpController
from mastl_cli.envs import EnvState, Obstacles, get_env, min_obstacle_distance, sample_obstacles
from mastl_cli.errors import MastlError

ENV_NAMES = ("si", "di", "dubins")
STEPS = 250  # 7.5 s: time enough for every nominal agent to reach its collision
# A thin wall across y in [2.4, 3.6] at x = 2, far from the head-on pair on y = 1.
WALL = Obstacles(jnp.array([[2.0, 3.0]]), jnp.array([[0.03, 0.6]]), jnp.array([0.0]))


def scene(name):
    """Agents 0 and 1 head-on along y = 1, agent 2 driven into WALL; the double integrator and
    the car start at full speed toward their goals, from just outside sensing range."""
    env = get_env(name)
    starts = np.array([[1.6, 1.0], [2.4, 1.0], [1.0, 3.0]])
    goals = np.array([[3.0, 1.0], [1.0, 1.0], [3.0, 3.0]])
    if name == "si":
        agents = starts
    elif name == "di":
        agents = np.hstack([starts, [[0.5, 0.0], [-0.5, 0.0], [0.5, 0.0]]])
    else:
        agents = np.hstack([starts, [[0.0, 0.8], [math.pi, 0.8], [0.0, 0.8]]])
    return env, EnvState(jnp.asarray(agents, jnp.float32), jnp.asarray(goals, jnp.float32), WALL)


@partial(jax.jit, static_argnames=("controller", "params"))
def rollout(controller, state, params):
    """Per step: the head-on pair's centre distance and agent 2's distance to the wall."""
    def step(current, _):
        next_state = controller.env.step(current, controller(None, current, params), params)
        gap = jnp.linalg.norm(current.agents[0, :2] - current.agents[1, :2])
        return next_state, (gap, min_obstacle_distance(current)[2])

    return jax.lax.scan(step, state, None, length=STEPS)[1]


@pytest.fixture(scope="module", params=ENV_NAMES)
def scenes(request):
    env, state = scene(request.param)
    runs = {kind: [np.asarray(x) for x in rollout(controller, state, env.params)]
            for kind, controller in (("cbf-qp", CbfQpController(env)),
                                     ("nominal", NominalController(env)))}
    return env, runs


def test_head_on_pair_never_touches_under_cbf_qp_but_collides_under_nominal(scenes):
    env, runs = scenes
    contact = 2 * env.params.agent_radius
    assert runs["cbf-qp"][0].min() >= contact
    assert runs["nominal"][0].min() < contact


def test_agent_driven_into_a_wall_stays_out_under_cbf_qp_but_enters_under_nominal(scenes):
    env, runs = scenes
    assert runs["cbf-qp"][1].min() >= env.params.agent_radius
    assert runs["nominal"][1].min() < 0
    # it gets close: the filter stops it near the barrier, not far before
    assert runs["cbf-qp"][1][-1] < env.params.agent_radius + 0.05


@partial(jax.jit, static_argnames=("env", "params"))
def crowded_states(env, params, key):
    """3 scenes of 12 moving agents among 6 obstacles in a 2 x 2 area, some overlapping: the
    QPs have many rows and some need slack."""
    keys = jax.random.split(key, 4)
    agents = jax.random.uniform(keys[0], (3, 12, env.state_dim), minval=-0.8, maxval=0.8)
    agents = agents.at[..., :2].set(
        jax.random.uniform(keys[1], (3, 12, 2), minval=0.0, maxval=params.area_size))
    goals = jax.random.uniform(keys[2], (3, 12, 2), minval=0.0, maxval=params.area_size)
    obstacles = jax.vmap(lambda k: sample_obstacles(k, 6, params.area_size, (0.1, 0.4)))(
        jax.random.split(keys[3], 3))
    return EnvState(agents, goals, obstacles)


@pytest.mark.parametrize("name", ENV_NAMES)
@pytest.mark.slow
def test_actions_stay_in_the_limits_under_jit_and_vmap(name):
    env = get_env(name)
    params = dataclasses.replace(env.params, area_size=2.0)
    states = crowded_states(env, params, jax.random.PRNGKey(7))
    controller = CbfQpController(env)

    @jax.jit
    def filtered_and_reference(batch):
        return (jax.vmap(controller, in_axes=(None, 0, None))(None, batch, params),
                jax.vmap(env.u_ref, in_axes=(0, None))(batch, params))

    actions, u_ref = (np.asarray(x) for x in filtered_and_reference(states))
    if name == "si":  # one env suffices to check the batched trace against an unbatched one
        last = jax.tree.map(lambda x: x[-1], states)
        np.testing.assert_allclose(actions[-1], np.asarray(jax.jit(controller, static_argnums=2)(
            None, last, params)), atol=1e-5)
    assert actions.shape == (3, 12, env.action_dim)
    assert np.all(np.abs(actions) <= env.action_limit(params))
    assert np.any(np.abs(actions - u_ref) > 1e-3)  # the filter acts somewhere


def test_get_controller_builds_a_hashable_cbf_qp_without_weights():
    controller, weights = get_controller("cbf-qp", get_env("di"), detour=False)
    assert isinstance(controller, CbfQpController) and weights is None
    assert hash(controller) == hash(CbfQpController(get_env("di")))


@pytest.mark.parametrize("settings", [{"k1": 0.0}, {"k2": -1.0}, {"slack_weight": math.inf},
                                      {"iterations": 0}, {"margin": -0.01}])
def test_bad_settings_raise(settings):
    with pytest.raises(CbfQpConfigError, match=next(iter(settings))):
        CbfQpController(get_env("si"), **settings)


def test_env_without_a_motion_model_is_refused():
    unknown = dataclasses.replace(get_env("si"), name="boat")
    with pytest.raises(MastlError, match="no motion model for env 'boat'"):
        CbfQpController(unknown)
