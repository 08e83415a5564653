"""The obstacle detour: constructed scenes, a brute-force NumPy reference on random scenes, and
closed loops where a safe controller stalls in front of a wall without it and arrives with it."""

import dataclasses
import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.control import NominalController, get_controller, resolve_controller
from mastl_cli.control.cbf_qp import CbfQpController
from mastl_cli.control.detour import DetourConfig, Detouring, detour_goals
from mastl_cli.envs import EnvState, Obstacles, attach_obstacle_grid, get_env, sample_obstacles
from mastl_cli.errors import MastlError

PARAMS = get_env("si").params  # sensing radius 0.5
NO_OBSTACLES = Obstacles(jnp.zeros((0, 2)), jnp.zeros((0, 2)), jnp.zeros((0,)))


def state_of(positions, goals, obstacles):
    return EnvState(jnp.asarray(positions, jnp.float32), jnp.asarray(goals, jnp.float32),
                    obstacles)


def box(center, half_size, angle=0.0):
    return Obstacles(jnp.array([center], jnp.float32), jnp.array([half_size], jnp.float32),
                     jnp.array([angle], jnp.float32))


@pytest.mark.slow
def test_blocked_straight_path_turns_left_by_the_first_clear_step():
    # a 0.2 x 0.8 box 0.3 m ahead: 30 and 60 degrees still graze it, 90 is clear
    state = state_of([[0.0, 0.0]], [[2.0, 0.0]], box((0.4, 0.0), (0.1, 0.4)))
    goal = np.asarray(detour_goals(state, PARAMS))[0]
    np.testing.assert_allclose(goal, [0.0, 0.5], atol=1e-6)


@pytest.mark.slow
def test_clear_path_near_goal_and_no_obstacles_leave_goals_unchanged():
    goals = [[2.0, 0.0], [1.0, 1.0]]
    beside = state_of([[0.0, 0.0], [0.0, 1.0]], goals, box((0.4, 0.5), (0.1, 0.1)))
    np.testing.assert_array_equal(detour_goals(beside, PARAMS), np.asarray(goals, np.float32))
    empty = state_of([[0.0, 0.0], [0.0, 1.0]], goals, NO_OBSTACLES)
    np.testing.assert_array_equal(detour_goals(empty, PARAMS), np.asarray(goals, np.float32))
    # a goal beyond a box but nearer than the box: the checked stretch ends at the goal
    short = state_of([[0.0, 0.0]], [[0.1, 0.0]], box((0.4, 0.0), (0.1, 0.4)))
    np.testing.assert_allclose(detour_goals(short, PARAMS), [[0.1, 0.0]])


def test_enclosed_agent_keeps_its_goal():
    walls = Obstacles(jnp.array([[0.25, 0.0], [-0.25, 0.0], [0.0, 0.25], [0.0, -0.25]]),
                      jnp.array([[0.02, 0.3], [0.02, 0.3], [0.3, 0.02], [0.3, 0.02]]),
                      jnp.zeros(4))
    state = state_of([[0.0, 0.0]], [[2.0, 0.3]], walls)
    np.testing.assert_array_equal(detour_goals(state, PARAMS), state.goals)


def reference_detour(position, goal, obstacles, config, sensing_radius):
    """Plain loops: rotate, sample, test every obstacle by the rectangle distance formula."""
    def gap(point):
        best = math.inf
        for c, h, a in zip(obstacles.centers, obstacles.half_sizes, obstacles.angles):
            d = point - c
            local = np.array([math.cos(a) * d[0] + math.sin(a) * d[1],
                              -math.sin(a) * d[0] + math.cos(a) * d[1]])
            excess = np.abs(local) - h
            best = min(best, np.linalg.norm(np.maximum(excess, 0)) + min(excess.max(), 0))
        return best

    allowed = min(config.clearance, gap(position) - 0.01)
    step = config.straight_gap_step
    straight_allowed = allowed if step is None else min(
        config.clearance, math.floor((gap(position) - 0.01) / step) * step)
    to_goal = goal - position
    distance = np.linalg.norm(to_goal)
    reach = min(distance, sensing_radius)
    base = math.atan2(to_goal[1], to_goal[0])
    clear = []
    for turn in (0.0, *config.turns_deg):
        angle = base + math.radians(turn)
        direction = np.array([math.cos(angle), math.sin(angle)])
        points = [position + reach * (j + 1) / config.samples * direction
                  for j in range(config.samples)]
        cap = straight_allowed if turn == 0.0 else allowed
        clear.append((min(gap(p) for p in points) > cap, direction))
    if clear[0][0] or not any(ok for ok, _ in clear):
        return goal
    direction = next(d for ok, d in clear if ok)
    return position + reach * direction


@pytest.mark.slow
@pytest.mark.parametrize("step", [0.05, None])
def test_matches_a_brute_force_reference_on_random_scenes(step):
    config = DetourConfig(straight_gap_step=step)
    turned = 0
    for seed in range(20):
        key = jax.random.PRNGKey(seed)
        obstacles = sample_obstacles(key, 12, 3.0, (0.1, 0.6))
        points = np.asarray(jax.random.uniform(jax.random.fold_in(key, 1), (16, 2),
                                               minval=0.0, maxval=3.0))
        goals = np.asarray(jax.random.uniform(jax.random.fold_in(key, 2), (16, 2),
                                              minval=0.0, maxval=3.0))
        got = np.asarray(detour_goals(state_of(points, goals, obstacles), PARAMS, config))
        numpy_obstacles = Obstacles(*(np.asarray(x, np.float64) for x in obstacles))
        for i in range(16):
            expected = reference_detour(points[i].astype(np.float64), goals[i].astype(np.float64),
                                        numpy_obstacles, config, PARAMS.sensing_radius)
            np.testing.assert_allclose(got[i], expected, atol=1e-4)
            turned += not np.allclose(expected, goals[i])
    assert turned > 10  # the scenes exercise the turns, not only the pass-through


# jitted (each layout compiles once): eager, the op-by-op dispatch took 16 s of the suite
jitted_detour_goals = jax.jit(detour_goals, static_argnames=("params", "config"))


def straight_path_blocked(own_gap, ahead_gap, config):
    """Whether the detour turns an agent at the origin heading for (2, 0) over a long wall
    own_gap below it, with a box ahead whose underside leaves the path ahead_gap clear."""
    walls = Obstacles(jnp.array([[0.0, -own_gap - 0.1], [0.45, ahead_gap + 0.1]], jnp.float32),
                      jnp.array([[1.0, 0.1], [0.15, 0.1]], jnp.float32), jnp.zeros(2))
    state = state_of([[0.0, 0.0]], [[2.0, 0.0]], walls)
    return not np.allclose(np.asarray(jitted_detour_goals(state, PARAMS, config))[0], [2.0, 0.0])


@pytest.mark.parametrize("ahead_gap, blocked", [(0.12, False), (0.09, True)])
def test_the_straight_verdict_holds_while_the_own_gap_moves_within_a_step(ahead_gap, blocked):
    # the agent slides over the wall at gaps 0.115-0.155 m, one 0.05 m step of gap - 0.01: the
    # verdict stays; capped by the exact own gap it flips at 0.13 m, the two-step cycle
    config = DetourConfig()
    verdicts = [straight_path_blocked(own, ahead_gap, config)
                for own in np.linspace(0.115, 0.155, 9)]
    assert verdicts == [blocked] * len(verdicts)
    exact = dataclasses.replace(config, straight_gap_step=None)
    assert [straight_path_blocked(own, 0.12, exact) for own in (0.125, 0.145)] == [False, True]


def test_obstacle_grid_gives_the_dense_detour_goals():
    # many obstacles (the grid is attached from 64 on), some crowding one corner so that more
    # than `nearby_obstacles` are near an agent and long ones span several cells
    params = dataclasses.replace(PARAMS, area_size=6.0, n_obstacles=96)
    config = DetourConfig(stall_speed=None)
    turned = 0
    for seed in range(2):
        key = jax.random.PRNGKey(seed)
        spread = sample_obstacles(key, 72, 6.0, (0.1, 0.9))
        corner = sample_obstacles(jax.random.fold_in(key, 3), 24, 1.2, (0.05, 0.3))
        obstacles = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), spread, corner)
        points = jax.random.uniform(jax.random.fold_in(key, 1), (64, 2), minval=0.0, maxval=6.0)
        points = points.at[:16].multiply(0.2)  # among the corner's obstacles
        goals = jax.random.uniform(jax.random.fold_in(key, 2), (64, 2), minval=0.0, maxval=6.0)
        dense = state_of(points, goals, obstacles)
        gridded = attach_obstacle_grid(dense, params)
        assert gridded.obstacle_grid is not None
        expected = np.asarray(jitted_detour_goals(dense, params, config))
        np.testing.assert_array_equal(np.asarray(jitted_detour_goals(gridded, params, config)),
                                      expected)
        turned += int(np.sum(np.any(expected != np.asarray(goals), axis=-1)))
    assert turned > 10


@partial(jax.jit, static_argnames=("controller", "params", "steps"))
def final_position(controller, state, params, steps):
    def step(current, _):
        return controller.env.step(current, controller(None, current, params), params), None

    return jax.lax.scan(step, state, None, length=steps)[0].agents[:, :2]


@pytest.mark.parametrize("env_name", ["si", "di", "dubins"])
def test_cbf_qp_stalls_before_a_wall_and_detours_around_it(env_name):
    env = get_env(env_name)
    wall = box((1.0, 1.0), (0.05, 0.4))
    start = {"si": [0.4, 1.0], "di": [0.4, 1.0, 0.0, 0.0], "dubins": [0.4, 1.0, 0.0, 0.0]}
    state = state_of([start[env_name]], [[1.6, 1.0]], wall)
    plain = CbfQpController(env)
    steps = 1500
    stalled = np.asarray(final_position(plain, state, env.params, steps))[0]
    arrived = np.asarray(final_position(Detouring(plain), state, env.params, steps))[0]
    assert stalled[0] < 0.95 and np.linalg.norm(stalled - [1.6, 1.0]) > 0.5
    assert np.linalg.norm(arrived - [1.6, 1.0]) < 0.1


def test_resolve_controller_wraps_the_safe_kinds_only_and_by_default():
    env = get_env("di")
    detoured, _ = get_controller("cbf-qp", env)
    assert isinstance(detoured, Detouring) and detoured.name == "cbf-qp"
    plain, _ = get_controller("cbf-qp", env, detour=False)
    assert isinstance(plain, CbfQpController)
    for name in ("dubins", "si"):
        assert isinstance(get_controller("cbf-qp", get_env(name))[0], Detouring)
        assert isinstance(get_controller("cbf-qp", get_env(name), detour=False)[0],
                          CbfQpController)
    nominal, _, kind = resolve_controller("nominal", env, detour=True)
    assert isinstance(nominal, NominalController) and kind == "nominal"
    assert hash(Detouring(plain)) == hash(Detouring(CbfQpController(env)))


def test_learned_kinds_detour_round_agents_by_default_and_others_when_asked(tmp_path):
    from mastl_cli.control import AGENT_CLEARANCE
    from mastl_cli.control.gcbf import GcbfController

    car = get_env("dubins")
    assert get_controller("cbf-qp", car)[0].config.agent_clearance is None
    asked, _ = get_controller("cbf-qp", car, detour_agents=True)
    assert asked.config.agent_clearance == AGENT_CLEARANCE
    from mastl_cli.control import _with_detour

    learned = _with_detour(GcbfController(car), car, None)
    assert learned.config.agent_clearance == AGENT_CLEARANCE
    assert _with_detour(GcbfController(car), car, None, False).config.agent_clearance is None
    assert isinstance(_with_detour(GcbfController(get_env("di")), get_env("di"), False),
                      GcbfController)  # no detour, so no agents either
    single = get_env("si")  # gated by its action's velocity, it detours round agents too
    detoured = _with_detour(GcbfController(single), single, None)
    assert isinstance(detoured, Detouring) and detoured.config.agent_clearance == AGENT_CLEARANCE
    assert _with_detour(GcbfController(single), single, None, False).config.agent_clearance is (
        None)
    with pytest.raises(MastlError, match="leave out --no-detour"):
        get_controller("cbf-qp", car, detour=False, detour_agents=True)


def test_detour_words_say_what_a_run_detours_round_whatever_the_defaults():
    from mastl_cli.control import detour_words
    from mastl_cli.io.eval_csv import run_settings

    car, di, single = get_env("dubins"), get_env("di"), get_env("si")
    for env in (car, di):
        assert detour_words(env, "gcbf+qp", None, None) == "obstacles+agents"
        assert detour_words(env, "gcbf+qp", True, True) == "obstacles+agents"
        assert detour_words(env, "gcbf+qp", False, None) == "off"  # no detour, no agents
        assert detour_words(env, "gcbf+qp", None, False) == "obstacles"
        assert detour_words(env, "cbf-qp", None, None) == "obstacles"  # agents: learned only
        assert detour_words(env, "cbf-qp", None, True) == "obstacles+agents"
    assert detour_words(single, "gcbf+qp", None, None) == "obstacles+agents"
    assert detour_words(single, "gcbf+qp", None, False) == "obstacles"
    assert detour_words(car, "nominal", None, None) == "off"  # never detoured
    # eval's resume check compares these words, so a detoured run is not resumed as a plain one
    assert run_settings(8, "gcbf+qp", "yield", 50, "", "obstacles") != run_settings(
        8, "gcbf+qp", "yield", 50, "", "off")


@pytest.mark.slow
def test_detour_passes_goals_through_exactly_without_obstacles():
    env = get_env("dubins")
    params = dataclasses.replace(env.params, n_obstacles=0)
    state = env.reset(jax.random.PRNGKey(3), params, 8)
    controller = CbfQpController(env)
    act = jax.jit(lambda c, s: c(None, s, params), static_argnums=0)  # eager took 12 s
    np.testing.assert_array_equal(act(Detouring(controller), state), act(controller, state))


@dataclass(frozen=True)
class GoalRecorder:
    """A controller that records the goals it is asked to reach."""

    env: object
    seen: list = dataclasses.field(default_factory=list, compare=False, hash=False)
    name: str = "recorder"

    def __call__(self, weights, state, params):
        self.seen.append(np.asarray(state.goals))
        return jnp.zeros((state.agents.shape[0], 2))


@pytest.mark.slow
def test_only_stalled_or_sliding_agents_are_detoured():
    env = get_env("di")
    wall = box((0.6, 0.0), (0.1, 0.4))  # 0.5 m ahead of agents at x = 0
    agents = [[0.0, 0.0, 0.5, 0.0],   # approaching its goal: left alone
              [0.0, 0.0, 0.0, 0.01],  # stalled: detoured
              [0.4, 0.0, 0.0, 0.3]]   # 0.1 m from the wall, sliding along it: detoured
    recorder = GoalRecorder(env)
    Detouring(recorder)(None, state_of(agents, [[2.0, 0.0]] * 3, wall), env.params)
    goals = recorder.seen[0]
    np.testing.assert_allclose(goals[0], [2.0, 0.0])
    assert goals[1][1] > 0.2 and goals[2][1] > 0.2  # turned left


@dataclass(frozen=True)
class FixedActions:
    """A controller that records the goals it is asked to reach and always acts the same."""

    env: object
    actions: tuple
    seen: list = dataclasses.field(default_factory=list, compare=False, hash=False)
    name: str = "fixed"

    def __call__(self, weights, state, params):
        self.seen.append(np.asarray(state.goals))
        return jnp.asarray(self.actions, jnp.float32)


def test_a_single_integrator_is_stalled_by_what_its_controller_does():
    # no velocity in its state: the one its controller's action gives (asked first, at the
    # agent's own goal) gates the turns that agents cause; an obstacle turns it whatever it does
    env = get_env("si")
    config = DetourConfig(agent_clearance=0.1)
    wall = box((0.6, 3.0), (0.1, 0.4))  # 0.5 m ahead of the agent at (0, 3)
    # 0 and 1 each with an agent parked 0.2 m ahead (the path touches it), 0 moving, 1 stalled
    agents = [[1.0, 1.0], [1.0, 2.0], [1.2, 1.0], [1.2, 2.0], [0.0, 3.0]]
    goals = [[2.0, 1.0], [2.0, 2.0], [1.2, 1.0], [1.2, 2.0], [2.0, 3.0]]
    actions = ((0.5, 0.0), (0.0, 0.01), (0.0, 0.0), (0.0, 0.0), (0.5, 0.0))
    controller = FixedActions(env, actions)
    Detouring(controller, config)(None, state_of(agents, goals, wall), env.params)
    asked, followed = controller.seen
    np.testing.assert_array_equal(asked, np.asarray(goals, np.float32))
    np.testing.assert_allclose(followed[[0, 2, 3]], [[2.0, 1.0], [1.2, 1.0], [1.2, 2.0]])
    assert followed[1][1] > 2.2 and followed[4][1] > 3.2  # turned left, 4 though it moves
    # without a stall speed every blocked agent is turned, and the controller asked once
    ungated = FixedActions(env, actions)
    Detouring(ungated, DetourConfig(agent_clearance=0.1, stall_speed=None))(
        None, state_of(agents, goals, wall), env.params)
    (only,) = ungated.seen
    assert only[0][1] > 1.2


def test_an_agent_in_the_way_blocks_the_path_only_when_agents_are_asked_for():
    # a parked agent 0.2 m ahead: the path at 30 degrees passes its centre at 0.1 m (touching),
    # at 60 degrees 0.173 m (a gap of 0.073 m), at 90 degrees 0.2 m (a gap of 0.1 m)
    state = state_of([[1.0, 1.0], [1.2, 1.0]], [[2.0, 1.0], [1.2, 1.0]], NO_OBSTACLES)
    np.testing.assert_array_equal(detour_goals(state, PARAMS), state.goals)
    for clearance, turn_deg in ((0.05, 60.0), (0.09, 90.0)):
        goal = np.asarray(detour_goals(state, PARAMS, DetourConfig(agent_clearance=clearance)))
        turn = math.radians(turn_deg)
        np.testing.assert_allclose(goal[0], [1 + 0.5 * math.cos(turn), 1 + 0.5 * math.sin(turn)],
                                   atol=1e-5)
        np.testing.assert_array_equal(goal[1], state.goals[1])  # at its goal: nothing to detour
    # 0.7 m ahead: the checked 0.5 m ends 0.2 m from its centre, a gap of 0.1 m: no turn
    far = state_of([[1.0, 1.0], [1.7, 1.0]], [[2.0, 1.0], [1.7, 1.0]], NO_OBSTACLES)
    config = DetourConfig(agent_clearance=0.05)
    np.testing.assert_array_equal(detour_goals(far, PARAMS, config), far.goals)
