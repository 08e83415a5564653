"""A hand-designed decentralized CBF-QP controller: no learning, one small QP per agent.

Agent i keeps a distance barrier to every neighbour j in its graph and to every LiDAR hit q,

    h = ||p_i - p_j||^2 - (2 r + margin)^2,    h = ||p_i - q||^2 - (r + margin)^2,

and picks the action nearest the env's u_ref (within the action box) that keeps each barrier's
condition, with a heavily weighted slack where the box makes that impossible:

* single integrator (p' = u, relative degree 1):  h' + k1 h >= 0;
* double integrator and Dubins car (relative degree 2 in position): the exponential CBF
  h2 = h' + k1 h, h2' + k2 h2 >= 0, i.e. h'' + (k1 + k2) h' + k1 k2 h >= 0, with
  p'' = u / mass for the double integrator and, for the car at heading th and speed v,
  p'' = [-v sin(th) th' + cos(th) a, v cos(th) th' + sin(th) a], th' = turn_rate_per_control u0,
  a = u1.

Neighbours are taken to keep their current velocity (the single integrator's state has none,
so there they count as standing still), and each agent of a pair takes half of the pair's
condition, so the two halves add up to it when both agents run this controller. LiDAR hits are
static and agent i takes all of their condition.

For the single integrator the guarantee survives the env's Euler step: h is convex in p, so
h after a step of dt is at least h + dt h' >= (1 - k1 dt) h >= 0 once both agents' rows hold
(u = 0 satisfies every row of a safe state, so they can, up to the slack's tiny give). The
second-order conditions hold only in continuous time and without the action box; the slack
takes up what they miss. Agents can stall where their u_ref points straight into an obstacle:
a local minimum this memoryless filter does not escape.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax.numpy as jnp
from jax import Array

from mastl_cli.control.qp import DEFAULT_ITERATIONS, solve_box_qp
from mastl_cli.envs import Env, EnvState, WorldParams
from mastl_cli.envs.geometry import safe_norm
from mastl_cli.errors import MastlError

# Rows are divided by the norm of their action coefficients (so the slack is measured in action
# units along the row's normal) unless that is below this: a row the action barely moves would
# otherwise get an enormous slack price it cannot pay.
_MIN_ROW_NORM = 1e-6


class CbfQpConfigError(MastlError):
    """CBF-QP settings that cannot work: an env it has no model of, or a non-positive gain."""


class _Motion(NamedTuple):
    """How an agent's position responds to its action u: p' = velocity + B u at relative
    degree 1, p' = velocity and p'' = B u at relative degree 2."""

    velocity: Array  # [N, 2]
    input_matrix: Array  # [N, 2, A]


def _single_integrator_motion(agents: Array, params) -> _Motion:
    n_agents = agents.shape[0]
    return _Motion(jnp.zeros((n_agents, 2), agents.dtype),
                   jnp.broadcast_to(jnp.eye(2, dtype=agents.dtype), (n_agents, 2, 2)))


def _double_integrator_motion(agents: Array, params) -> _Motion:
    n_agents = agents.shape[0]
    return _Motion(agents[:, 2:4],
                   jnp.broadcast_to(jnp.eye(2, dtype=agents.dtype) / params.mass,
                                    (n_agents, 2, 2)))


def _dubins_car_motion(agents: Array, params) -> _Motion:
    theta, speed = agents[:, 2], agents[:, 3]
    cos, sin = jnp.cos(theta), jnp.sin(theta)
    turn = params.turn_rate_per_control * speed
    input_matrix = jnp.stack([jnp.stack([-turn * sin, cos], axis=-1),
                              jnp.stack([turn * cos, sin], axis=-1)], axis=-2)
    return _Motion(speed[:, None] * jnp.stack([cos, sin], axis=-1), input_matrix)


# env name -> (relative degree of position, motion model)
_MOTION_MODELS: dict[str, tuple[int, Callable[[Array, WorldParams], _Motion]]] = {
    "si": (1, _single_integrator_motion),
    "di": (2, _double_integrator_motion),
    "dubins": (2, _dubins_car_motion),
}


@dataclass(frozen=True)
class CbfQpController:
    """Decentralized CBF-QP safety filter around the env's u_ref; `weights` is unused (None).

    k1, k2: barrier decay rates (1/s); the single integrator uses k1 only. margin: distance (m)
    added to the contact distances 2r and r. slack_weight: price of violating a (normalised)
    barrier row, per squared action unit; iterations: projected Newton steps of the QP.

    Why these defaults: k1 must make h2 = h' + k1 h positive when a neighbour enters the
    sensing radius R at the top closing speed c, i.e. k1 > 2 R c / (R^2 - (2r + margin)^2),
    6.8 for two cars at 0.8 m/s (with k1 = k2 = 3 such pairs collided); for the single
    integrator k1 dt <= 1 keeps the module docstring's Euler-step guarantee. With k1 = k2 = 10
    and margin 0.02, on 16 episodes of 8 agents among 8 obstacles in 4 x 4 (1500 steps), no
    single- or double-integrator agent and 1 car of 128 touched anything; under the nominal
    controller 55 % did.
    """

    env: Env
    k1: float = 10.0
    k2: float = 10.0
    margin: float = 0.02
    slack_weight: float = 1e4
    iterations: int = DEFAULT_ITERATIONS
    name: str = "cbf-qp"

    def __post_init__(self):
        if self.env.name not in _MOTION_MODELS:
            raise CbfQpConfigError(
                f"cbf-qp has no motion model for env '{self.env.name}'; it supports "
                f"{', '.join(_MOTION_MODELS)}.")
        positive = {"k1": self.k1, "k2": self.k2, "slack_weight": self.slack_weight,
                    "iterations": self.iterations}
        for name, value in positive.items():
            if not (0 < value < math.inf):
                raise CbfQpConfigError(f"cbf-qp {name} must be positive and finite, got {value}.")
        if not 0 <= self.margin < math.inf:
            raise CbfQpConfigError(f"cbf-qp margin must be 0 or more, got {self.margin}.")

    def __call__(self, weights, state: EnvState, params: WorldParams) -> Array:
        return self.filter(self.env.u_ref(state, params), state, params)

    def filter(self, reference: Array, state: EnvState, params: WorldParams) -> Array:
        """The action nearest `reference` [N, A] (within the action box) that keeps every
        barrier row: the controller is this filter applied to u_ref."""
        G, b, mask = self.barrier_rows(state, params)
        limit = self.env.action_limit(params)
        return solve_box_qp(reference, G, b, mask, -limit, limit, self.slack_weight,
                            self.iterations)

    def barrier_rows(self, state: EnvState, params: WorldParams) -> tuple[Array, Array, Array]:
        """Each agent's barrier conditions as rows G u + b >= 0: G [N, C, A], b and mask
        [N, C], over C = K neighbour slots then n_rays LiDAR slots of the env's graph."""
        degree, motion_model = _MOTION_MODELS[self.env.name]
        graph = self.env.graph(state, params)
        motion = motion_model(state.agents, params)
        positions = state.agents[:, :2]
        n_neighbours, n_rays = graph.neighbour_indices.shape[1], graph.lidar_hits.shape[1]

        offsets = jnp.concatenate([positions[:, None] - positions[graph.neighbour_indices],
                                   positions[:, None] - graph.lidar_hits], axis=1)
        relative_velocity = jnp.concatenate(
            [motion.velocity[:, None] - motion.velocity[graph.neighbour_indices],
             jnp.broadcast_to(motion.velocity[:, None], (positions.shape[0], n_rays, 2))],
            axis=1)
        radius = jnp.concatenate([jnp.full(n_neighbours, 2 * params.agent_radius + self.margin),
                                  jnp.full(n_rays, params.agent_radius + self.margin)])
        share = jnp.concatenate([jnp.full(n_neighbours, 0.5), jnp.ones(n_rays)])
        mask = jnp.concatenate([graph.neighbour_mask, graph.lidar_mask], axis=1)

        h = jnp.sum(offsets**2, axis=-1) - radius**2
        h_dot = 2 * jnp.sum(offsets * relative_velocity, axis=-1)
        if degree == 1:
            uncontrolled = h_dot + self.k1 * h
        else:
            uncontrolled = (2 * jnp.sum(relative_velocity**2, axis=-1)
                            + (self.k1 + self.k2) * h_dot
                            + self.k1 * self.k2 * h)
        G = 2 * jnp.einsum("ncp,npa->nca", offsets, motion.input_matrix)
        b = share * uncontrolled
        scale = jnp.maximum(safe_norm(G), _MIN_ROW_NORM)
        return G / scale[..., None], b / scale, mask
