"""The planner's losses: smooth STL robustness of the plan and achievability under GCBF+.

L = -lambda_stl * robustness~(spec, plan) + lambda_ach * D(rollout, plan), averaged over agents
and episodes. Two forms of D, both rolled out through the (frozen) safe controller and the
dynamics, with gradients through both:
  paper  the paper's definition: the agents follow the whole plan synchronously, heading for
         g_t during steps [k t, k (t + 1)), and D = sum_t ||p(k (t + 1)) - g_t||_2. (The paper
         writes p(k t); we compare g_t with the position at the end of its own segment, the
         first step at which the follower would accept it, so D = 0 is reachable.) Each
         k-step segment is rematerialised (jax.checkpoint) so memory stays O(T) states.
  code   the paper's code's cheaper form: k steps toward g_0 only, squared distance.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs import Env, EnvState, WorldParams
from mastl_cli.stl import CompiledSpec

ACHIEVABILITY = ("paper", "code", "none")
ROBUSTNESS_TRACES = ("plan", "reach")


def stl_robustness(spec: CompiledSpec, waypoints: Array, temperature: float,
                   operator: str) -> Array:
    """Smooth robustness of each agent's plan [..., N] (spec time t = waypoint t)."""
    return spec.robustness(waypoints, temperature, operator)


def entry_points(start: Array, waypoints: Array, goal_radius: float) -> Array:
    """Where a straight-line follower first comes within `goal_radius` of each waypoint
    [..., T+1, 2], heading from `start` [..., 2] to waypoint 0, then from each such point to
    the next waypoint (a waypoint already within the radius is reached where the agent stands).

    The follower records its position when it reaches a waypoint (mastl_cli.sim.closed_loop),
    and with the paper's intervals the agents run late, so that position lies on the radius,
    not at the waypoint: this is the reach trace the spec is finally scored on."""

    def step(previous, waypoint):
        offset = previous - waypoint
        gap = jnp.sqrt(jnp.sum(offset**2, axis=-1, keepdims=True) + 1e-12)
        entry = jnp.where(gap < goal_radius, previous, waypoint + goal_radius * offset / gap)
        return entry, entry

    _, entries = jax.lax.scan(step, start, jnp.moveaxis(waypoints, -2, 0))
    return jnp.moveaxis(entries, 0, -2)


def trace_robustness(spec: CompiledSpec, waypoints: Array, starts: Array, trace: str,
                     goal_radius: float, temperature: float, operator: str) -> Array:
    """Smooth robustness [..., N] that the STL term maximises. "plan": of the waypoints (the
    paper's). "reach": the smaller of the waypoints' and their entry points'; a reach position
    between a waypoint and its entry point then satisfies the spec whenever both do (box
    robustness is concave in the position and these specs are monotone in their predicates)."""
    robustness = stl_robustness(spec, waypoints, temperature, operator)
    if trace == "plan":
        return robustness
    entries = entry_points(starts, waypoints, goal_radius)
    return jnp.minimum(robustness, stl_robustness(spec, entries, temperature, operator))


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
    gap_sq = jnp.sum((reached - waypoints[:, :segments]) ** 2, axis=-1)
    if kind == "code":
        return gap_sq[:, 0]
    # sqrt(x + eps): the norm's gradient is undefined at 0
    return jnp.sum(jnp.sqrt(gap_sq + 1e-8), axis=-1)


def _closeness(offsets: Array, distance: float) -> Array:
    """Sum of relu(distance - |offset|)^2 over offsets [N, N, ...] between different agents."""
    gaps = jnp.sqrt(jnp.sum(offsets**2, axis=-1) + 1e-8)  # sqrt(x + eps): smooth at 0
    others = ~jnp.eye(offsets.shape[0], dtype=bool).reshape(offsets.shape[:2] + (1,) * (
        gaps.ndim - 2))
    return jnp.sum(jnp.where(others, jax.nn.relu(distance - gaps) ** 2, 0.0))


def separation(waypoints: Array, distance: float) -> Array:
    """Crowding of one episode's plan [N, T+1, 2]: sum over agent pairs of
    relu(distance - ||g_t^i - g_t^j||)^2, averaged over t and agents. Agents whose waypoints
    coincide queue and block each other under the safe controller; this keeps them apart at
    equal plan times (all agents of a spec visit its regions at similar t)."""
    n_agents, n_times = waypoints.shape[:2]
    offsets = waypoints[:, None] - waypoints[None, :]
    return _closeness(offsets, distance) / (2 * n_agents * n_times)


def parking(waypoints: Array, distance: float) -> Array:
    """How much finished agents block the others, for one episode's plan [N, T+1, 2]: a
    finished agent stops at its last waypoint and stays there, so that point should keep
    `distance` from every waypoint of every other agent, at any plan time. Sum over
    (i, j != i, t) of relu(distance - ||g_T^i - g_t^j||)^2, averaged over agents and times."""
    n_agents, n_times = waypoints.shape[:2]
    offsets = waypoints[:, None, -1:] - waypoints[None, :, :]
    return _closeness(offsets, distance) / (n_agents * n_times)


class PlanLoss(NamedTuple):
    total: Array
    robustness: Array  # mean smooth robustness
    achievability: Array  # mean D
    separation: Array  # mean crowding
    parking: Array  # mean blocking by finished agents


def planner_loss(waypoints: Array, starts: EnvState, *, spec: CompiledSpec, env: Env,
                 params: WorldParams, controller: Callable, controller_weights,
                 interval: int, kind: str, temperature: float, operator: str,
                 lambda_stl: float, lambda_ach: float, separation_distance: float = 0.0,
                 lambda_sep: float = 0.0, robustness_target: float | None = None,
                 trace: str = "plan", goal_radius: float = 0.3, parking_distance: float = 0.0,
                 lambda_park: float = 0.0, plan_target: float | None = None) -> PlanLoss:
    """Loss of a batch of plans [B, N, T+1, 2] from their episodes' start states [B, ...].

    With `robustness_target`, robustness counts only up to it (the STL term is a hinge): a plan
    robust enough leaves the other terms to act, and every agent's plan, not the average, is
    pushed to the target. Reach positions lie within the goal radius of their waypoints, so a
    target above the goal radius is what makes the followed trajectory satisfy the spec.
    `trace` picks what the STL term scores (trace_robustness). With `plan_target`, the plan's
    own robustness counts too, up to that second hinge: a plan robust by more than the goal
    radius satisfies the spec wherever within the radius its waypoints are reached, from any
    side, as when the safe controller makes an agent swerve."""
    robustness = trace_robustness(spec, waypoints, starts.agents[..., :2], trace, goal_radius,
                                  temperature, operator)
    if robustness_target is not None:
        robustness = jnp.minimum(robustness, robustness_target)
    plan_term = jnp.zeros((), waypoints.dtype)
    if plan_target is not None:
        plan_term = jnp.mean(jnp.minimum(
            stl_robustness(spec, waypoints, temperature, operator), plan_target))
    frozen = jax.lax.stop_gradient(controller_weights)
    gaps = jax.vmap(lambda start, plan: achievability(
        kind, env, params, controller, frozen, start, plan, interval))(starts, waypoints)
    # the lambdas may be traced (a schedule), so a term is skipped on its distance alone
    crowding = jnp.mean(jax.vmap(lambda plan: separation(plan, separation_distance))(
        waypoints)) if separation_distance > 0 else jnp.zeros((), waypoints.dtype)
    blocking = jnp.mean(jax.vmap(lambda plan: parking(plan, parking_distance))(
        waypoints)) if parking_distance > 0 else jnp.zeros((), waypoints.dtype)
    rho, d = jnp.mean(robustness), jnp.mean(gaps)
    return PlanLoss(-lambda_stl * (rho + plan_term) + lambda_ach * d + lambda_sep * crowding
                    + lambda_park * blocking, rho, d, crowding, blocking)
