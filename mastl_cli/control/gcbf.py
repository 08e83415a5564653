"""GCBF+ (Zhang et al.): a graph CBF h and a policy pi, both one attention GNN layer.

The applied action is clip(2 pi + u_ref). Training (mastl_cli.control.train_gcbf) asks h to be
negative on unsafe states, positive on safe ones, to satisfy h_dot + alpha h >= 0 along the
policy's one-step look-ahead, and pi to match the action of a per-agent QP on a slowly updated
target CBF. This module holds the networks, the labels and the loss; all pure functions.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.control.qp import project_one_halfspace
from mastl_cli.envs import Env, EnvState, Graph, WorldParams, is_unsafe
from mastl_cli.envs.geometry import dot, squared_norm
from mastl_cli.nn.gnn import GnnConfig, apply_gnn, init_gnn
from mastl_cli.nn.mlp import apply_dense, apply_mlp, init_dense, init_mlp


@dataclass(frozen=True)
class GcbfConfig:
    gnn: GnnConfig = GnnConfig(width=64, layers=1)
    head_width: int = 64
    alpha: float = 1.0  # class-K gain of h_dot + alpha h >= 0
    margin: float = 0.02  # eps of every hinge
    label_horizon: int = 32  # a state is safe if no unsafe state follows within this many steps
    cone_reach: float = 4.0  # in agent radii: neighbours this close and closing in are unsafe
    coef_unsafe: float = 1.0
    coef_safe: float = 1.0
    coef_h_dot: float = 0.01
    coef_action: float = 1e-4
    qp_slack_weight: float = 1e3
    # whether the h_dot hinge of an agent with neither label also moves the CBF; GCBF+'s code
    # lets it move only the policy there, so the CBF is shaped by the labels alone
    unlabelled_h_dot_fits_cbf: bool = True


def default_config(env_name: str) -> GcbfConfig:
    """The reference recipe's per-env choices: SI has no velocity, so it needs no look-ahead
    for its safe label; Dubins weighs the QP imitation less."""
    if env_name == "si":
        return GcbfConfig(label_horizon=1)
    if env_name == "dubins":
        return GcbfConfig(coef_action=1e-5)
    return GcbfConfig()


def init_weights(key: Array, env: Env, config: GcbfConfig) -> dict:
    edge_dim = env.edge_embedding(jnp.zeros((1, env.state_dim))).shape[-1]
    keys = jax.random.split(key, 6)
    width, head = config.gnn.width, config.head_width
    return {
        "cbf": {"gnn": init_gnn(keys[0], edge_dim, config.gnn),
                "head": init_mlp(keys[1], (width, head)),
                "out": init_dense(keys[2], head, 1)},
        "policy": {"gnn": init_gnn(keys[3], edge_dim, config.gnn),
                   "head": init_mlp(keys[4], (width, head)),
                   # starts near zero, so training begins from the nominal controller
                   "out": init_dense(keys[5], head, env.action_dim, scale=0.01)},
    }


def cbf_values(cbf_weights: dict, graph: Graph) -> Array:
    """h per agent [N], in (-1, 1)."""
    features = apply_mlp(cbf_weights["head"], apply_gnn(cbf_weights["gnn"], graph))
    return jnp.tanh(apply_dense(cbf_weights["out"], features)[:, 0])


def policy_outputs(policy_weights: dict, graph: Graph) -> Array:
    features = apply_mlp(policy_weights["head"], apply_gnn(policy_weights["gnn"], graph))
    return apply_dense(policy_weights["out"], features)


def gcbf_actions(weights: dict, state: EnvState, graph: Graph, env: Env,
                 params: WorldParams) -> Array:
    u_ref = env.u_ref(state, params)
    return env.clip_action(2.0 * policy_outputs(weights["policy"], graph) + u_ref, params)


# Neighbour slot counts the policy is also compiled for, besides all of them (GcbfController).
NEIGHBOUR_SLOT_OPTIONS = (1, 2, 4)


def fewest_neighbour_slots(actions: Callable[[Graph], Array], graph: Graph,
                           episode_axis: str | None) -> Array:
    """actions(graph) on the graph cut to the fewest neighbour slots of NEIGHBOUR_SLOT_OPTIONS
    (or all) that hold every agent's neighbours in every episode of the vmapped axis
    `episode_axis` (None: one episode, not vmapped): the same actions
    (Graph.with_neighbour_slots), for a fraction of the GNN's work where agents are sparse.
    The bound is taken over all episodes so that the choice is one branch for the batch;
    per episode, vmap would compute every branch."""
    slots = graph.neighbour_indices.shape[1]
    options = sorted({k for k in NEIGHBOUR_SLOT_OPTIONS if k < slots} | {slots})
    busiest = jnp.max(jnp.sum(graph.neighbour_mask, axis=1))
    if episode_axis is not None:
        busiest = jax.lax.pmax(busiest, episode_axis)
    branch = jnp.searchsorted(jnp.asarray(options), busiest)  # first option >= busiest
    return jax.lax.switch(branch, [partial(lambda k, g: actions(g.with_neighbour_slots(k)), k)
                                   for k in options], graph)


@dataclass(frozen=True)
class GcbfController:
    """The learned safe controller behind the controller interface (weights passed apart).

    Rollouts (for_rollouts) set `cut_slots`: the policy then skips the neighbour slots that are
    masked in every episode (fewest_neighbour_slots), the episodes being vmapped along the
    axis named `episode_axis`, or one episode, not vmapped, where it is None. Elsewhere (under
    a vmap the controller is not told of, as in planner training) the cut would cost more
    than it saves."""

    env: Env
    name: str = "gcbf+"
    cut_slots: bool = False
    episode_axis: str | None = None

    def for_rollouts(self, episode_axis: str | None) -> GcbfController:
        return dataclasses.replace(self, cut_slots=True, episode_axis=episode_axis)

    def __call__(self, weights, state: EnvState, params: WorldParams) -> Array:
        graph = self.env.graph(state, params)
        actions = lambda g: gcbf_actions(weights, state, g, self.env, params)
        if not self.cut_slots:
            return actions(graph)
        return fewest_neighbour_slots(actions, graph, self.episode_axis)


def own_barrier_condition(cbf_weights: dict, state: EnvState, actions: Array, env: Env,
                          params: WorldParams, alpha: float, graph: Graph | None = None
                          ) -> tuple[Array, Array]:
    """The learned CBF condition h_dot + alpha h >= 0 of each agent, linearised in its own
    action at `actions`: (gain [N, A], offset [N]) with condition ~ gain . u + offset.

    h_dot is the one-step difference along env.step, as in training. The neighbours' next
    states are held fixed (frozen_neighbours), so one backward pass gives every agent's
    derivative in its own action; for a one-layer GNN that is the Jacobian's diagonal exactly.
    `graph`: env.graph(state, params), where the caller has it already.
    """
    h = cbf_values(cbf_weights, env.graph(state, params) if graph is None else graph)

    def h_after(step_actions):
        return cbf_values(cbf_weights, env.graph(env.step(state, step_actions, params), params,
                                                 frozen_neighbours=True))

    h_next, pullback = jax.vjp(h_after, actions)
    (gain,) = pullback(jnp.ones_like(h_next))
    gain = gain / params.dt
    offset = (h_next - h) / params.dt + alpha * h - jnp.sum(gain * actions, axis=-1)
    return gain, offset


@dataclass(frozen=True)
class GcbfQpController:
    """GCBF+ with its learned CBF as a run-time filter: the policy's action, moved the least
    that makes each agent's linearised learned condition hold (project_one_halfspace, with a
    slack where the action box does not allow it). Same weights as gcbf+."""

    env: Env
    alpha: float
    slack_weight: float
    name: str = "gcbf+qp"

    def __call__(self, weights, state: EnvState, params: WorldParams) -> Array:
        graph = self.env.graph(state, params)
        policy_actions = gcbf_actions(weights, state, graph, self.env, params)
        gain, offset = own_barrier_condition(weights["cbf"], state, policy_actions, self.env,
                                             params, self.alpha, graph)
        limit = self.env.action_limit(params)
        return project_one_halfspace(policy_actions, gain, offset, self.slack_weight, -limit,
                                     limit)


def _closing_in(offset: Array, closing_velocity: Array, radius: float, reach: float) -> Array:
    """Within `reach` and moving so that the straight line passes within `radius`."""
    distance_sq = squared_norm(offset)
    along = dot(offset, closing_velocity)
    speed_sq = squared_norm(closing_velocity)
    miss_sq = distance_sq - along**2 / jnp.where(speed_sq > 0, speed_sq, 1.0)
    return (distance_sq < reach**2) & (along > 0) & (speed_sq > 0) & (miss_sq < radius**2)


def unsafe_agents(state: EnvState, graph: Graph, env: Env, params: WorldParams,
                  config: GcbfConfig) -> Array:
    """[N] bool: in collision, or (with velocity in the state) heading into a collision: a
    neighbour within cone_reach radii whose relative motion passes within 2r, or a LiDAR hit
    within cone_reach - 1 radii that the agent's motion passes within r of."""
    r = params.agent_radius
    collision = is_unsafe(state, params)
    if env.state_dim == 2:
        return collision
    # edge features are [dx, dy, dvx, dvy] of sender minus receiver for DI and Dubins alike
    neighbours = graph.neighbour_features
    toward_agent = _closing_in(neighbours[..., :2], -neighbours[..., 2:4], 2 * r,
                               config.cone_reach * r) & graph.neighbour_mask
    hits = graph.lidar_features
    toward_obstacle = _closing_in(hits[..., :2], -hits[..., 2:4], r,
                                  (config.cone_reach - 1) * r) & graph.lidar_mask
    return collision | jnp.any(toward_agent, axis=1) | jnp.any(toward_obstacle, axis=1)


def safe_labels(unsafe: Array, horizon: int) -> Array:
    """unsafe [T, ...] along a rollout -> safe [T, ...]: no unsafe step in [t, t + horizon)
    (the window is cut at the end of the rollout)."""
    counts = jnp.cumsum(unsafe.astype(jnp.int32), axis=0)
    steps = unsafe.shape[0]
    padded = jnp.concatenate([jnp.zeros_like(counts[:1]), counts], axis=0)
    end = jnp.minimum(jnp.arange(steps) + horizon, steps)
    within = padded[end] - padded[jnp.arange(steps)]
    return within == 0


class LossTerms(NamedTuple):
    """Sums and counts over a batch, so that hinge means weigh every labelled agent alike."""

    unsafe_hinge: Array
    unsafe_count: Array
    safe_hinge: Array
    safe_count: Array
    h_dot_hinge: Array
    action_error: Array
    agents: Array
    unsafe_correct: Array
    safe_correct: Array
    h_dot_correct: Array


def _loss_terms(weights: dict, target_cbf: dict, state: EnvState, safe: Array, unsafe: Array,
                env: Env, params: WorldParams, config: GcbfConfig) -> LossTerms:
    graph = env.graph(state, params)
    h = cbf_values(weights["cbf"], graph)
    u_ref = env.u_ref(state, params)
    actions = gcbf_actions(weights, state, graph, env, params)
    next_state = env.step(state, actions, params)
    next_graph = env.graph(next_state, params)
    h_next = cbf_values(weights["cbf"], next_graph)
    condition = (h_next - h) / params.dt + config.alpha * h
    if not config.unlabelled_h_dot_fits_cbf:
        frozen = jax.lax.stop_gradient(weights["cbf"])
        h_frozen = jax.lax.stop_gradient(h)
        condition_for_policy = ((cbf_values(frozen, next_graph) - h_frozen) / params.dt
                                + config.alpha * h_frozen)
        condition = jnp.where(safe | unsafe, condition, condition_for_policy)

    # the QP label: each agent alone, linearising the target CBF in its own action at u_ref,
    # with the one backward pass that gcbf+qp uses at run time
    gain, offset = own_barrier_condition(target_cbf, state, u_ref, env, params, config.alpha,
                                         graph)
    n_agents = h.shape[0]
    limit = env.action_limit(params)
    u_qp = jax.lax.stop_gradient(project_one_halfspace(u_ref, gain, offset,
                                                       config.qp_slack_weight, -limit, limit))
    margin = config.margin
    return LossTerms(
        unsafe_hinge=jnp.sum(jax.nn.relu(h + margin) * unsafe),
        unsafe_count=jnp.sum(unsafe),
        safe_hinge=jnp.sum(jax.nn.relu(-h + margin) * safe),
        safe_count=jnp.sum(safe),
        h_dot_hinge=jnp.sum(jax.nn.relu(-condition + margin)),
        action_error=jnp.sum((actions - u_qp) ** 2),
        agents=jnp.asarray(n_agents, h.dtype),
        unsafe_correct=jnp.sum((h < 0) & unsafe),
        safe_correct=jnp.sum((h > 0) & safe),
        h_dot_correct=jnp.sum(condition >= 0),
    )


def gcbf_loss(weights: dict, target_cbf: dict, states: EnvState, safe: Array, unsafe: Array,
              env: Env, params: WorldParams, config: GcbfConfig) -> tuple[Array, dict]:
    """Loss over a batch of states [B, N, ...] with labels [B, N]; returns (loss, metrics)."""
    terms = jax.vmap(lambda s, sf, us: _loss_terms(weights, target_cbf, s, sf, us, env,
                                                   params, config))(states, safe, unsafe)
    totals = LossTerms(*(jnp.sum(t) for t in terms))
    losses = {
        "unsafe": totals.unsafe_hinge / jnp.maximum(totals.unsafe_count, 1),
        "safe": totals.safe_hinge / jnp.maximum(totals.safe_count, 1),
        "h_dot": totals.h_dot_hinge / totals.agents,
        "action": totals.action_error / totals.agents,
    }
    loss = (config.coef_unsafe * losses["unsafe"] + config.coef_safe * losses["safe"]
            + config.coef_h_dot * losses["h_dot"] + config.coef_action * losses["action"])
    metrics = {**{f"loss_{k}": v for k, v in losses.items()},
               "acc_unsafe": totals.unsafe_correct / jnp.maximum(totals.unsafe_count, 1),
               "acc_safe": totals.safe_correct / jnp.maximum(totals.safe_count, 1),
               "acc_h_dot": totals.h_dot_correct / totals.agents}
    return loss, metrics
