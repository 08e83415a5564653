"""The learned planners: GNN-ODE (the paper's) and its ODE ablation, as pure functions.

GNN-ODE reads each agent's graph at t = 0 (its K nearest neighbours and LiDAR hits, as the
controller sees them) and writes that agent's plan:
  features f_i = GNN(graph_i)                          (attention layers of mastl_cli.nn.gnn)
  g_0      = p_i + s * tanh(head([f_i, p_i]))
  g_{t+1}  = g_t + s * tanh(MLP([g_t, t / T, c_i]))    unrolled with lax.scan, t = 0..T-1
with s = step_scale (10 m in the paper, the default). One forward pass plans every agent;
nothing depends on N, so weights trained with 8 agents plan for any N. The best s depends on
the spec: with 10, waypoints that no deadline of the spec pins down can drift tens of metres
away, pushed by the separation loss, and the followers never finish (branch on DubinsCar: 13 %
success at N = 8 with s = 10, 88 % with s = 1); with 1, deadlines that need long early moves
are harder to meet (seq: 70 % with 10, 44 % with 1). `mastl train --step-scale` chooses.

Two additions to the paper's ODE, both switchable: the normalised time t / T (an autonomous
2-D field cannot revisit a region in another direction, which loop-shaped specs need) and a
context c_i = tanh(Dense(f_i)) from the GNN, so agents that start close can be sent to
different points of a shared region. ODE (the ablation) is the same MLP with g_0 = p_i, no GNN
and no context: each agent plans blind to the others.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs import Env, EnvState, WorldParams
from mastl_cli.errors import MastlError
from mastl_cli.nn.gnn import GnnConfig, apply_gnn, init_gnn
from mastl_cli.nn.mlp import apply_dense, apply_mlp, init_dense, init_mlp

PLANNERS = ("gnn-ode", "ode")


@dataclass(frozen=True)
class PlannerConfig:
    kind: str = "gnn-ode"  # or "ode"
    gnn: GnnConfig = GnnConfig(width=64, layers=2)
    ode_hidden: tuple[int, ...] = (64, 64)
    step_scale: float = 10.0  # s, in metres, as in the paper
    context_dim: int = 16  # width of the GNN context fed to the ODE; 0 = the paper's ODE
    time_input: bool = True
    # radius of the planning graph (neighbours and LiDAR at t = 0); None: the controller's
    # sensing radius R. At R = 0.5 m an agent of 8 in the 4 m area sees 0.3 others on average
    graph_radius: float | None = None
    # a planner for a spec file with named specs: their names, in file order; each agent's
    # is a one-hot [len] input to the GNN-ODE's head and to the ODE, so one planner serves
    # every composition of the team. (): one spec for every agent
    spec_names: tuple[str, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "spec_names", tuple(self.spec_names))  # from JSON
        if self.graph_radius is not None and not self.graph_radius > 0:
            raise MastlError(f"the planning graph's radius must be positive, got "
                             f"{self.graph_radius}")
        if self.kind not in PLANNERS:
            raise MastlError(f"unknown planner '{self.kind}'; the learned planners are "
                             f"{', '.join(PLANNERS)}")

    @property
    def uses_gnn(self) -> bool:
        return self.kind == "gnn-ode"

    @property
    def ode_context_dim(self) -> int:
        return self.context_dim if self.uses_gnn else 0


def init_planner(key: Array, env: Env, config: PlannerConfig) -> dict:
    gnn_key, head_key, context_key, ode_key = jax.random.split(key, 4)
    n_specs = len(config.spec_names)
    ode_in = 2 + int(config.time_input) + config.ode_context_dim + n_specs
    weights = {"ode": _small_last_layer(ode_key, (ode_in, *config.ode_hidden, 2))}
    if config.uses_gnn:
        edge_dim = env.edge_embedding(jnp.zeros((1, env.state_dim))).shape[-1]
        width = config.gnn.width
        weights["gnn"] = init_gnn(gnn_key, edge_dim, config.gnn)
        # starts near g_0 = p: the first plans are the ODE's, refined from there
        weights["head"] = _small_last_layer(head_key, (width + env.state_dim + n_specs, width,
                                                       2))
        if config.context_dim:
            weights["context"] = init_dense(context_key, width, config.context_dim)
    return weights


def _small_last_layer(key: Array, sizes: tuple[int, ...]) -> dict:
    """An MLP whose output starts near 0, so a fresh planner's steps are small: with the
    s * tanh steps (s = 10 in a 4 m area) a default init would throw waypoints metres away."""
    mlp = init_mlp(key, sizes)
    mlp[f"layer_{len(sizes) - 2}"] = init_dense(jax.random.fold_in(key, 1), sizes[-2],
                                                sizes[-1], scale=0.01)
    return mlp


def plan_waypoints(weights: dict, state: EnvState, env: Env, params: WorldParams,
                   config: PlannerConfig, length: int, spec_ids: Array | None = None) -> Array:
    """Waypoints [N, length + 1, 2] for the agents of one episode (vmap for batches); for a
    planner of named specs, `spec_ids` [N] is each agent's index in config.spec_names."""
    position = state.agents[:, :2]
    n_agents = position.shape[0]
    if config.spec_names and spec_ids is None:
        raise MastlError("this planner plans a team with named specs: give each agent's spec")
    task = (jax.nn.one_hot(spec_ids, len(config.spec_names), dtype=position.dtype)
            if config.spec_names else jnp.zeros((n_agents, 0), position.dtype))
    if config.uses_gnn:
        # at planning time an agent has no goal yet: its goal slot points at itself
        graph_params = params if config.graph_radius is None else dataclasses.replace(
            params, sensing_radius=config.graph_radius)
        graph = env.graph(state._replace(goals=position), graph_params)
        features = apply_gnn(weights["gnn"], graph)
        head_in = jnp.concatenate([features, state.agents, task], axis=-1)
        start = position + config.step_scale * jnp.tanh(
            apply_mlp(weights["head"], head_in, activate_last=False))
        context = (jnp.tanh(apply_dense(weights["context"], features)) if config.context_dim
                   else jnp.zeros((n_agents, 0), position.dtype))
    else:
        start = position
        context = jnp.zeros((n_agents, 0), position.dtype)
    context = jnp.concatenate([context, task], axis=-1)

    def step(waypoint, t):
        inputs = [waypoint, context]
        if config.time_input:
            inputs.insert(1, jnp.full((n_agents, 1), t / length, waypoint.dtype))
        delta = apply_mlp(weights["ode"], jnp.concatenate(inputs, axis=-1),
                          activate_last=False)
        following = waypoint + config.step_scale * jnp.tanh(delta)
        return following, following

    _, rest = jax.lax.scan(step, start, jnp.arange(length, dtype=position.dtype))
    return jnp.concatenate([start[:, None], jnp.swapaxes(rest, 0, 1)], axis=1)
