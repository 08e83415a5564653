"""The planner's loss: a weighted sum of small terms, one function each (TERMS).

L = sum over terms of weight(progress) * term(plans, starts), each term averaged over agents and
episodes: -robustness~(spec, plan) (hinged), achievability D(rollout, plan) under the frozen
GCBF+, separation and parking (agents' waypoints apart), workspace (waypoints inside the
area and the spec's regions), length (the path each agent drives) and obstacle (the path
kept clear of the episode's obstacles); the trainer adds
crowding (waypoints a rollout reached at nearly the same step, apart). A term's weight and
optional ramp are fields of the training config (PlannerTrainConfig), so a new term is one
function and one key. Two forms of D, both rolled out through the (frozen) safe controller and
the dynamics, with gradients through both:
  paper  the paper's definition: the agents follow the whole plan synchronously, heading for
         g_t during steps [k t, k (t + 1)), and D = sum_t ||p(k (t + 1)) - g_t||_2. (The paper
         writes p(k t); we compare g_t with the position at the end of its own segment, the
         first step at which the follower would accept it, so D = 0 is reachable.) Each
         k-step segment is rematerialised (jax.checkpoint) so memory stays O(T) states.
  code   the paper's code's cheaper form: k steps toward g_0 only, squared distance.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.dsl import spec as s
from mastl_cli.envs import Env, EnvState, Obstacles, WorldParams, signed_distance_to_obstacles
from mastl_cli.envs.geometry import squared_norm
from mastl_cli.planning.measures import outside_edges
from mastl_cli.stl import CompiledSpec

ACHIEVABILITY = ("paper", "code", "none")
ROBUSTNESS_TRACES = ("plan", "reach")
# points checked on each straight segment of a plan's path against the obstacles: obstacle
# sides are 0.1 m or more and waypoints about 0.5 m apart, so a segment crossing an obstacle
# has a point inside its clearance
PATH_SAMPLES = 4


def stl_robustness(spec: CompiledSpec, waypoints: Array, temperature: float,
                   operator: str) -> Array:
    """Smooth robustness of each agent's plan [..., N] (spec time t = waypoint t)."""
    return spec.robustness(waypoints, temperature, operator)


def _entries_by_time(start: Array, waypoints: Array, goal_radius: float) -> Array:
    """entry_points with time leading: [T+1, ..., 2]."""

    def step(previous, waypoint):
        offset = previous - waypoint
        gap = jnp.sqrt(squared_norm(offset) + 1e-12)[..., None]
        entry = jnp.where(gap < goal_radius, previous, waypoint + goal_radius * offset / gap)
        return entry, entry

    _, entries = jax.lax.scan(step, start, jnp.moveaxis(waypoints, -2, 0))
    return entries


@partial(jax.custom_vjp, nondiff_argnums=(2,))
def entry_points(start: Array, waypoints: Array, goal_radius: float) -> Array:
    """Where a straight-line follower first comes within `goal_radius` of each waypoint
    [..., T+1, 2], heading from `start` [..., 2] to waypoint 0, then from each such point to
    the next waypoint (a waypoint already within the radius is reached where the agent stands).

    The follower records its position when it reaches a waypoint (mastl_cli.sim.closed_loop),
    and with the paper's intervals the agents run late, so that position lies on the radius,
    not at the waypoint: this is the reach trace the spec is finally scored on.

    Its gradient is written out (_entry_points_backward): autodiff of the scan saved seven
    intermediates per step and read them back in a second loop of as many small ops, which
    was about half of a refinement step on the CPU (signal, N = 32)."""
    return jnp.moveaxis(_entries_by_time(start, waypoints, goal_radius), 0, -2)


def _entry_points_forward(start, waypoints, goal_radius):
    entries = entry_points(start, waypoints, goal_radius)
    return entries, (start, waypoints, entries)


def _entry_points_backward(goal_radius, residuals, cotangent):
    """Each entry is its previous one projected onto the ball of radius r around its
    waypoint: e = p where p lies inside it, else e = w + r o / g with o = p - w and
    g = sqrt(|o|^2 + eps), whose Jacobian in p is (r / g) (I - u u^T) with u = o / g and in w
    is I less that. Both are symmetric, so each step's pull-back is a few multiply-adds, and
    what the steps share (o, g, inside) comes from the saved entries at once."""
    start, waypoints, entries = residuals
    previous = jnp.concatenate([start[..., None, :], entries[..., :-1, :]], axis=-2)
    offset = previous - waypoints
    gap = jnp.sqrt(squared_norm(offset) + 1e-12)[..., None]
    inside = gap < goal_radius
    unit = offset / gap

    def back(later, step):  # `later`: the cotangent the next entry passes to this one
        entry_cotangent, unit, gap, inside = step
        pulled = entry_cotangent + later
        along = (unit[..., 0] * pulled[..., 0] + unit[..., 1] * pulled[..., 1])[..., None]
        towards_previous = jnp.where(inside, pulled, goal_radius / gap * (
            pulled - unit * along))
        return towards_previous, pulled - towards_previous

    time_first = lambda a: jnp.moveaxis(a, -2, 0)
    start_cotangent, waypoint_cotangents = jax.lax.scan(
        back, jnp.zeros_like(start),
        (time_first(cotangent), time_first(unit), time_first(gap), time_first(inside)),
        reverse=True)
    return start_cotangent, jnp.moveaxis(waypoint_cotangents, 0, -2)


entry_points.defvjp(_entry_points_forward, _entry_points_backward)


def trace_robustness(spec: CompiledSpec, waypoints: Array, starts: Array, trace: str,
                     goal_radius: float, temperature: float, operator: str) -> Array:
    """Smooth robustness [..., N] that the STL term maximises. "plan": of the waypoints (the
    paper's). "reach": the smaller of the waypoints' and their entry points'; a reach position
    between a waypoint and its entry point then satisfies the spec whenever both do (box
    robustness is concave in the position and these specs are monotone in their predicates)."""
    if trace == "plan":
        return stl_robustness(spec, waypoints, temperature, operator)
    entries = entry_points(starts, waypoints, goal_radius)
    # one robustness call on both traces: half the small ops of two, on the CPU
    both = stl_robustness(spec, jnp.stack([waypoints, entries]), temperature, operator)
    return jnp.minimum(both[0], both[1])


def follow_synchronously(env: Env, params: WorldParams, controller: Callable, weights,
                         start: EnvState, waypoints: Array, interval: int,
                         segments: int) -> Array:
    """Positions [N, segments, 2] at the end of each k-step segment, heading for waypoint t
    during segment t (one episode; gradients flow through controller and dynamics)."""

    @jax.checkpoint
    def segment(agents, goal):
        def step(agents, _):
            state = start._replace(agents=agents, goals=goal)
            return env.step(state, controller(weights, state, params), params).agents, None

        agents, _ = jax.lax.scan(step, agents, None, length=interval)
        return agents, agents[:, :2]

    goals = jnp.swapaxes(waypoints[:, :segments], 0, 1)  # [segments, N, 2]
    _, positions = jax.lax.scan(segment, start.agents, goals)
    return jnp.swapaxes(positions, 0, 1)


def achievability(kind: str, env: Env, params: WorldParams, controller: Callable, weights,
                  start: EnvState, waypoints: Array, interval: int) -> Array:
    """D per agent [N] for one episode."""
    if kind == "none":
        return jnp.zeros(waypoints.shape[0], waypoints.dtype)
    segments = waypoints.shape[1] if kind == "paper" else 1
    reached = follow_synchronously(env, params, controller, weights, start, waypoints,
                                   interval, segments)
    gap_sq = squared_norm(reached - waypoints[:, :segments])
    if kind == "code":
        return gap_sq[:, 0]
    # sqrt(x + eps): the norm's gradient is undefined at 0
    return jnp.sum(jnp.sqrt(gap_sq + 1e-8), axis=-1)


def _closeness(offsets: Array, distance: float) -> Array:
    """Sum of relu(distance - |offset|)^2 over offsets [N, N, ...] between different agents."""
    gaps = jnp.sqrt(squared_norm(offsets) + 1e-8)  # sqrt(x + eps): smooth at 0
    others = ~jnp.eye(offsets.shape[0], dtype=bool).reshape(offsets.shape[:2] + (1,) * (
        gaps.ndim - 2))
    return jnp.sum(jnp.where(others, jax.nn.relu(distance - gaps) ** 2, 0.0))


def separation(waypoints: Array, distance: float, window: int = 0) -> Array:
    """Crowding of one episode's plan [N, T+1, 2]: sum over agent pairs and over plan times t,
    t' with |t - t'| <= window of relu(distance - ||g_t^i - g_t'^j||)^2, averaged over t and
    agents. Agents whose waypoints coincide queue and block each other under the safe
    controller; this keeps them apart at equal plan times (all agents of a spec visit its
    regions at similar t). Followers fall behind their plan by different amounts, so in the
    closed loop agent i at waypoint t meets agent j near waypoint t' != t: `window` covers
    that drift."""
    n_agents, n_times = waypoints.shape[:2]
    total = _closeness(waypoints[:, None] - waypoints[None, :], distance)
    for shift in range(1, min(window, n_times - 1) + 1):
        # every ordered pair (i later, j earlier) once; as the same-step sum, each pair twice
        later, earlier = waypoints[:, shift:], waypoints[:, :-shift]
        total = total + 2 * _closeness(later[:, None] - earlier[None, :], distance)
    return total / (2 * n_agents * n_times)


def parking(waypoints: Array, distance: float) -> Array:
    """How much finished agents block the others, for one episode's plan [N, T+1, 2]: a
    finished agent stops at its last waypoint and stays there, so that point should keep
    `distance` from every waypoint of every other agent, at any plan time. Sum over
    (i, j != i, t) of relu(distance - ||g_T^i - g_t^j||)^2, averaged over agents and times."""
    n_agents, n_times = waypoints.shape[:2]
    offsets = waypoints[:, None, -1:] - waypoints[None, :, :]
    return _closeness(offsets, distance) / (n_agents * n_times)


def realized_times(reach_step: Array, interval: int) -> Array:
    """The step [..., T+1] (float) at which a rollout reached each waypoint, from its
    reach steps [..., T+1] (-1: not reached): a waypoint not reached is put `interval` steps
    per waypoint after the last one that was (after step 0 if none was)."""
    index = jnp.arange(reach_step.shape[-1])
    reached = reach_step >= 0
    last = jax.lax.cummax(jnp.where(reached, index, -1), axis=reach_step.ndim - 1)
    last_step = jnp.where(last >= 0, jnp.take_along_axis(reach_step, jnp.maximum(last, 0),
                                                         axis=-1), 0)
    return jnp.where(reached, reach_step, last_step + interval * (index - last)).astype(
        jnp.float32)


def crowding(waypoints: Array, times: Array, distance: float, window: float) -> Array:
    """Crowding of one episode's plan [N, T+1, 2] as the closed loop meets it: sum over pairs
    of waypoints of different agents that a rollout reached within `window` steps of each
    other (`times` [N, T+1], realized_times) of relu(distance - gap)^2, over 2 N (T+1).
    Separation compares equal plan times; followers run late by different amounts, and where
    they bunch up in a goal region the safe controller fails (bench/notes/2026-12-18-*)."""
    n_agents, n_times = waypoints.shape[:2]
    points = waypoints.reshape(n_agents * n_times, 2)
    steps = times.reshape(n_agents * n_times)
    agent = jnp.repeat(jnp.arange(n_agents), n_times)
    gaps = jnp.sqrt(squared_norm(points[:, None] - points[None]) + 1e-8)  # smooth at 0
    counted = (jnp.abs(steps[:, None] - steps[None]) <= window) & (agent[:, None]
                                                                  != agent[None])
    return jnp.sum(jnp.where(counted, jax.nn.relu(distance - gaps) ** 2, 0.0)) / (
        2 * n_agents * n_times)


def path_points(start: Array, waypoints: Array, samples: int = PATH_SAMPLES) -> Array:
    """Points [..., (T+1) samples, 2] on the straight path an agent drives from `start`
    [..., 2] through its waypoints [..., T+1, 2], `samples` per segment, each segment's end
    (its waypoint) included."""
    path = jnp.concatenate([start[..., None, :], waypoints], axis=-2)
    fractions = jnp.arange(1, samples + 1, dtype=waypoints.dtype) / samples
    steps = jnp.diff(path, axis=-2)  # [..., T+1, 2]
    points = path[..., :-1, None, :] + fractions[:, None] * steps[..., None, :]
    return points.reshape(*waypoints.shape[:-2], -1, 2)


def obstacle_distances(start: Array, waypoints: Array, obstacles: Obstacles) -> Array:
    """[N, P, M] signed distance (m; <= 0 inside) of each agent's path points (path_points;
    `start` [N, 2], `waypoints` [N, T+1, 2]) to each of one episode's obstacles."""
    points = path_points(start, waypoints)
    distances = signed_distance_to_obstacles(points.reshape(-1, 2), obstacles)
    return distances.reshape(*points.shape[:2], -1)


def path_clearance(start: Array, waypoints: Array, obstacles: Obstacles) -> Array:
    """[N]: how near (m) each agent's path comes to an obstacle (<= 0: it crosses one; inf
    without obstacles)."""
    return jnp.min(obstacle_distances(start, waypoints, obstacles), axis=(-2, -1),
                   initial=jnp.inf)


def workspace_bounds(spec: s.Spec, area_size: float, inset: float = 0.0
                     ) -> tuple[tuple[float, float], tuple[float, float]]:
    """((x_low, y_low), (x_high, y_high)): the area [0, L]^2 grown to hold every region of the
    spec, where its waypoints belong (a region beyond the area may still be visited). With
    `inset` (m), a side that reaches the edge of what plan_measures counts as outside
    (measures.outside_edges) without crossing it is pulled `inset` inside that edge: the
    workspace term is a soft penalty, and with its bound on that edge the waypoints of a plan
    that visits a region lying along it end up a few cm past it
    (bench/notes/2026-12-17-ce-and-refine-rate.md). A region beyond the edge keeps its side."""
    low, high = [0.0, 0.0], [area_size, area_size]
    for region in spec.regions:
        if isinstance(region, s.Box):
            reach = (region.size[0] / 2, region.size[1] / 2)
        else:
            reach = (region.radius, region.radius)
        for axis in range(2):
            low[axis] = min(low[axis], region.center[axis] - reach[axis])
            high[axis] = max(high[axis], region.center[axis] + reach[axis])
    edge_low, edge_high = outside_edges(area_size)
    for axis in range(2):
        if low[axis] >= edge_low:
            low[axis] = max(low[axis], edge_low + inset)
        if high[axis] <= edge_high:
            high[axis] = min(high[axis], edge_high - inset)
    return (low[0], low[1]), (high[0], high[1])


def inside_limits(context: LossContext, dtype) -> tuple[Array, Array]:
    """(low [2], high [2]): where a plan counts as inside: the edge of
    measures.outside_edges, or the workspace's side where a spec's region lies beyond that
    edge (workspace_bounds)."""
    edge_low, edge_high = outside_edges(context.params.area_size)
    low, high = (jnp.asarray(corner, dtype) for corner in context.workspace)
    return jnp.minimum(low, edge_low), jnp.maximum(high, edge_high)


def plan_overshoot(waypoints: Array, context: LossContext) -> Array:
    """[N]: how far (m) each agent's waypoints [N, T+1, 2] go, at most, beyond inside_limits."""
    low, high = inside_limits(context, waypoints.dtype)
    beyond = jnp.maximum(jax.nn.relu(low - waypoints), jax.nn.relu(waypoints - high))
    return jnp.max(beyond, axis=(-2, -1))


class LossContext(NamedTuple):
    """What the terms read besides the plans and the training config."""
    spec: CompiledSpec
    env: Env
    params: WorldParams
    controller: Callable | None  # None where no term rolls out (test-time refinement)
    controller_weights: Any
    interval: int
    workspace: tuple[tuple[float, float], tuple[float, float]]  # workspace_bounds


# Each term: (plans [B, N, T+1, 2], starts [B, ...], context, config) -> a scalar to minimise.

def stl_term(waypoints: Array, starts: EnvState, context: LossContext, config) -> Array:
    """Minus the mean smooth robustness of what the trace scores (trace_robustness), counted
    up to config.robustness_target (a hinge: a plan robust enough leaves the other terms to
    act, and every agent's plan, not the average, is pushed to the target). Reach positions
    lie within the goal radius of their waypoints, so a target above the goal radius is what
    makes the followed trajectory satisfy the spec."""
    robustness = trace_robustness(context.spec, waypoints, starts.agents[..., :2],
                                  config.robustness_trace, config.goal_radius,
                                  config.temperature, config.operator)
    if config.robustness_target is not None:
        robustness = jnp.minimum(robustness, config.robustness_target)
    return -jnp.mean(robustness)


def plan_stl_term(waypoints: Array, starts: EnvState, context: LossContext, config) -> Array:
    """With config.plan_robustness_target, minus the plan's own smooth robustness up to that
    second hinge: a plan robust by more than the goal radius satisfies the spec wherever
    within the radius its waypoints are reached, from any side, as when the safe controller
    makes an agent swerve. 0 when off."""
    if config.plan_robustness_target is None:
        return jnp.zeros((), waypoints.dtype)
    return -jnp.mean(jnp.minimum(stl_robustness(context.spec, waypoints, config.temperature,
                                                config.operator),
                                 config.plan_robustness_target))


def achievability_term(waypoints: Array, starts: EnvState, context: LossContext,
                       config) -> Array:
    """Mean D (achievability) through the frozen controller."""
    frozen = jax.lax.stop_gradient(context.controller_weights)
    gaps = jax.vmap(lambda start, plan: achievability(
        config.achievability, context.env, context.params, context.controller, frozen, start,
        plan, context.interval))(starts, waypoints)
    return jnp.mean(gaps)


def separation_term(waypoints: Array, starts: EnvState, context: LossContext,
                    config) -> Array:
    if not config.separation_distance > 0:
        return jnp.zeros((), waypoints.dtype)
    samples = config.separation_samples
    # with samples, the path's points at equal plan times, `samples` per waypoint
    points = waypoints if samples == 0 else path_points(starts.agents[..., :2], waypoints,
                                                        samples)
    window = config.separation_window * max(samples, 1)
    return jnp.mean(jax.vmap(lambda plan: separation(
        plan, config.separation_distance, window))(points))


def parking_term(waypoints: Array, starts: EnvState, context: LossContext, config) -> Array:
    if not config.parking_distance > 0:
        return jnp.zeros((), waypoints.dtype)
    return jnp.mean(jax.vmap(lambda plan: parking(plan, config.parking_distance))(waypoints))


def workspace_term(waypoints: Array, starts: EnvState, context: LossContext,
                   config) -> Array:
    """Mean over waypoints of the squared distance outside the workspace (workspace_bounds):
    with nothing else pinning them, waypoints after the spec's last deadline drift off and the
    robots drive there before they finish."""
    low, high = (jnp.asarray(corner, waypoints.dtype) for corner in context.workspace)
    beyond = jax.nn.relu(low - waypoints) + jax.nn.relu(waypoints - high)
    return jnp.mean(squared_norm(beyond))


def path_lengths(start_positions: Array, waypoints: Array) -> Array:
    """[...]: the path each agent drives (m), from its start [..., 2] through its waypoints
    [..., T+1, 2]."""
    path = jnp.concatenate([start_positions[..., None, :], waypoints], axis=-2)
    steps = jnp.diff(path, axis=-2)
    # sqrt(x + eps): the norm's gradient is undefined at 0
    return jnp.sum(jnp.sqrt(squared_norm(steps) + 1e-8), axis=-1)


def length_term(waypoints: Array, starts: EnvState, context: LossContext, config) -> Array:
    """Mean over agents of the path an agent drives: from its start through every waypoint
    (m). Nothing else stops a plan from wandering between the places the spec asks for."""
    return jnp.mean(path_lengths(starts.agents[..., :2], waypoints))


def obstacle_term(waypoints: Array, starts: EnvState, context: LossContext,
                  config) -> Array:
    """Mean over agents of the sum over its path points and the episode's obstacles of
    relu(obstacle_clearance - signed distance)^2. The planner's GNN sees obstacles only in
    its LiDAR at t = 0 and nothing else in the loss sees them at all, so plans put waypoints
    inside obstacles and run straight through them; the safe controller then holds the agent
    in front, and it never finishes (DoubleIntegrator seq N = 8 with 8 obstacles, seeds 0-7:
    1 to 11 waypoints inside an obstacle per episode). 0 without obstacles."""
    if starts.obstacles.centers.shape[-2] == 0:
        return jnp.zeros((), waypoints.dtype)
    distances = jax.vmap(obstacle_distances)(starts.agents[..., :2], waypoints,
                                             starts.obstacles)
    intrusion = jax.nn.relu(config.obstacle_clearance - distances) ** 2
    return jnp.mean(jnp.sum(intrusion, axis=(-2, -1)))


class Term(NamedTuple):
    function: Callable[[Array, EnvState, LossContext, Any], Array]
    weight: str  # the training config's field holding the term's weight
    ramp: str | None = None  # its (start, end) field: the weight ramps from 0 in between


TERMS = {
    "stl": Term(stl_term, "lambda_stl"),
    "plan_stl": Term(plan_stl_term, "lambda_stl"),
    "achievability": Term(achievability_term, "lambda_ach"),
    "separation": Term(separation_term, "lambda_sep", "separation_ramp"),
    "parking": Term(parking_term, "lambda_park", "separation_ramp"),
    "workspace": Term(workspace_term, "lambda_workspace"),
    "length": Term(length_term, "lambda_length", "length_ramp"),
    "obstacle": Term(obstacle_term, "lambda_obstacle"),
}
# terms that roll out through the controller (test-time refinement leaves them out)
ROLLOUT_TERMS = ("achievability",)


def ramp_scale(ramp: tuple[float, float] | None, progress: Array) -> Array:
    """0 to 1 as `progress` (the share of the steps done) goes from ramp's start to its end;
    1 throughout without a ramp or with (0, 0)."""
    if ramp is None:
        return jnp.ones_like(progress)
    start, end = ramp
    scale = jnp.clip((progress - start) / max(end - start, 1e-9), 0.0, 1.0)
    return jnp.where(progress >= end, 1.0, scale)


class PlanLoss(NamedTuple):
    total: Array
    terms: dict  # name -> the term's (unweighted) value


def planner_loss(waypoints: Array, starts: EnvState, context: LossContext, config,
                 progress: Array | float = 1.0, leave_out: tuple[str, ...] = ()) -> PlanLoss:
    """Loss of a batch of plans [B, N, T+1, 2] from their episodes' start states [B, ...]:
    the sum of TERMS (but `leave_out`) with weights from `config`, ramped by `progress`. A term
    whose weight is 0 is not computed."""
    progress = jnp.asarray(progress, waypoints.dtype)
    total, values = jnp.zeros((), waypoints.dtype), {}
    for name, term in TERMS.items():
        weight = getattr(config, term.weight)
        if name in leave_out or weight == 0:
            continue
        values[name] = term.function(waypoints, starts, context, config)
        ramp = getattr(config, term.ramp) if term.ramp else None
        total = total + weight * ramp_scale(ramp, progress) * values[name]
    return PlanLoss(total, values)
