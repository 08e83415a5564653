"""gcbf+shield: the learned action, or the nominal one where the learned one stalls, through
cbf-qp's barrier filter. Stub learned controllers stand in for GCBF+ so that each case has a
known answer; the shipped di checkpoint is used only to check that the kind is wired up."""

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.control import resolve_controller
from mastl_cli.control.cbf_qp import CbfQpController
from mastl_cli.control.detour import Detouring
from mastl_cli.control.shield import ShieldConfig, ShieldedController, stalled_by_policy
from mastl_cli.envs import EnvState, Obstacles, get_env, min_obstacle_distance

DI = get_env("di")
NO_OBSTACLES = Obstacles(jnp.zeros((0, 2)), jnp.zeros((0, 2)), jnp.zeros((0,)))


@dataclass(frozen=True)
class FixedPolicy:
    """A learned controller's stand-in: the same action for every agent at every step."""

    action: tuple[float, float]
    env: object = DI
    name: str = "gcbf+qp"

    def __call__(self, weights, state, params):
        return jnp.broadcast_to(jnp.asarray(self.action, state.agents.dtype),
                                (state.agents.shape[0], 2))


def di_state(positions, goals, obstacles=NO_OBSTACLES, velocities=None):
    positions = np.asarray(positions, np.float32)
    velocities = np.zeros_like(positions) if velocities is None else velocities
    return EnvState(jnp.asarray(np.hstack([positions, velocities]), jnp.float32),
                    jnp.asarray(goals, jnp.float32), obstacles)


def test_stalled_means_away_from_the_goal_with_an_action_short_of_the_nominal_share():
    state = di_state([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]], [[1.0, 0.0], [1.05, 1.0], [2.0, 3.0]])
    nominal = jnp.asarray([[1.0, 0.0], [0.1, 0.0], [0.0, 1.0]])
    actions = jnp.asarray([[0.2, 0.0], [0.0, 0.0], [0.0, 0.3]])
    # agent 0: 0.2 < 0.25 of 1; agent 1: at its goal (0.05 m); agent 2: 0.3 >= 0.25
    assert stalled_by_policy(actions, nominal, state, ShieldConfig(stall_share=0.25)).tolist() == [
        True, False, False]
    # the default (1): agent 2's 0.3 is shorter than its nominal 1 too
    assert stalled_by_policy(actions, nominal, state, ShieldConfig()).tolist() == [
        True, False, True]
    assert stalled_by_policy(actions, nominal, state, ShieldConfig(stall_share=0.1)).tolist() == [
        False, False, False]


@partial(jax.jit, static_argnames=("controller", "steps"))
def rollout(controller, state, steps):
    def step(current, _):
        moved = DI.step(current, controller(None, current, DI.params), DI.params)
        return moved, (current.agents[:, :2], min_obstacle_distance(current))

    return jax.lax.scan(step, state, None, length=steps)[1]


def test_a_policy_that_stands_still_is_replaced_by_the_nominal_action_in_the_open():
    # two agents 3 m apart, nothing in sensing range: the filter has no active row
    state = di_state([[0.5, 0.5], [3.5, 3.5]], [[1.5, 0.5], [3.5, 3.55]])
    shield = ShieldedController(FixedPolicy((0.0, 0.0)), CbfQpController(DI))
    actions = shield(None, state, DI.params)
    nominal = DI.u_ref(state, DI.params)
    np.testing.assert_allclose(actions[0], nominal[0], atol=1e-5)  # stalled, away from its goal
    np.testing.assert_allclose(actions[1], 0.0, atol=1e-6)  # at its goal: the policy's zero
    paths, _ = rollout(shield, state, 400)
    # it is driven until it is within the goal tolerance, where the policy's zero takes over
    assert np.linalg.norm(np.asarray(paths[-1, 0]) - [1.5, 0.5]) < ShieldConfig().goal_tolerance
    still, _ = rollout(FixedPolicy((0.0, 0.0)), state, 400)
    np.testing.assert_allclose(np.asarray(still[-1, 0]), [0.5, 0.5])


def test_a_policy_faster_than_the_nominal_passes_unchanged_in_the_open():
    state = di_state([[0.5, 0.5]], [[3.0, 0.5]])
    nominal = float(np.linalg.norm(DI.u_ref(state, DI.params)))
    shield = ShieldedController(FixedPolicy((0.9, -0.4)), CbfQpController(DI))
    assert np.hypot(0.9, -0.4) > nominal  # so it is not stalled
    np.testing.assert_allclose(shield(None, state, DI.params), [[0.9, -0.4]], atol=1e-5)
    # slower than the nominal action: the nominal action stands in
    slow = ShieldedController(FixedPolicy((0.3, -0.2)), CbfQpController(DI))
    np.testing.assert_allclose(slow(None, state, DI.params), DI.u_ref(state, DI.params),
                               atol=1e-5)


def test_the_filter_keeps_a_policy_driving_into_a_wall_out_of_it():
    wall = Obstacles(jnp.array([[2.0, 1.0]]), jnp.array([[0.03, 0.6]]), jnp.array([0.0]))
    state = di_state([[1.0, 1.0]], [[3.0, 1.0]], wall, velocities=np.array([[0.5, 0.0]]))
    push = FixedPolicy((float(DI.action_limit(DI.params)), 0.0))
    _, shielded = rollout(ShieldedController(push, CbfQpController(DI)), state, 300)
    _, unshielded = rollout(push, state, 300)
    assert float(np.min(shielded)) >= DI.params.agent_radius
    assert float(np.min(unshielded)) < 0


@pytest.mark.parametrize("env_name", ["si", "di", "dubins"])
def test_every_env_defaults_to_the_shield_wired_to_its_shipped_checkpoint(env_name):
    controller, weights, kind = resolve_controller(None, get_env(env_name))
    assert kind == "gcbf+shield" and weights is not None
    assert isinstance(controller, Detouring) and controller.name == "gcbf+shield"
    assert isinstance(controller.inner, ShieldedController)
    assert controller.inner.learned.name == "gcbf+qp"
    assert controller.config.agent_clearance is not None  # round agents too


def test_the_shield_is_wired_to_the_shipped_checkpoint_without_the_detour():
    plain, _, _ = resolve_controller("gcbf+shield", DI, detour=False)
    assert isinstance(plain, ShieldedController)
    hash(plain)  # static under jit


@pytest.mark.slow
def test_the_shipped_shield_runs_under_jit_and_vmap_and_is_deterministic():
    from mastl_cli.sim.goal_reaching import GoalReachingConfig, goal_reaching

    controller, weights, _ = resolve_controller("gcbf+shield", DI)
    config = GoalReachingConfig(max_steps=40, chunk=40)
    runs = [goal_reaching(DI, DI.params, 4, [0, 1], controller, weights, config)
            for _ in range(2)]
    for a, b in zip(runs[0], runs[1]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert runs[0].safe.shape == (2, 4)
