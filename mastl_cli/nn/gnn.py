"""Attention message passing over the fixed-slot graphs of mastl_cli.envs.graph.

Each agent (receiver) has S incoming edge slots [K neighbours | goal | LiDAR hits]. A layer:
  message  m_ij = MLP_msg([e_ij, type_j, x_j, x_i])
  weight   w_ij = softmax over i's unmasked slots of MLP_gate(m_ij)
  update   x_i' = MLP_update(sum_j w_ij m_ij)
Node features x start empty (the one-hot type of the sender is the GCBF+ node feature); from
the second layer on, an agent sender brings the previous layer's feature of that agent
(gathered by index), while goal and LiDAR senders, which are not updated, bring zeros. Cost is
O(N S) per layer: linear in N.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs import N_NODE_TYPES, Graph
from mastl_cli.nn.mlp import apply_mlp, init_mlp


@dataclass(frozen=True)
class GnnConfig:
    width: int = 64  # hidden and output size of every MLP
    layers: int = 1


def init_gnn(key: Array, edge_dim: int, config: GnnConfig) -> dict:
    params = {}
    node_dim = 0
    for layer, layer_key in enumerate(jax.random.split(key, config.layers)):
        message_key, gate_key, update_key = jax.random.split(layer_key, 3)
        width = config.width
        params[f"layer_{layer}"] = {
            "message": init_mlp(message_key, (edge_dim + N_NODE_TYPES + 2 * node_dim, width,
                                              width)),
            "gate": init_mlp(gate_key, (width, width, 1)),
            "update": init_mlp(update_key, (width, width, width)),
        }
        node_dim = width
    return params


def apply_gnn(params: dict, graph: Graph) -> Array:
    """Per-agent features [N, width] of one graph (vmap for batches)."""
    n_agents, n_slots, _ = graph.edge_features.shape
    n_neighbours = graph.neighbour_indices.shape[1]
    dtype = graph.edge_features.dtype
    nodes = jnp.zeros((n_agents, 0), dtype)
    for layer in range(len(params)):
        p = params[f"layer_{layer}"]
        node_dim = nodes.shape[-1]
        static = jnp.zeros((n_agents, n_slots - n_neighbours, node_dim), dtype)
        senders = jnp.concatenate([nodes[graph.neighbour_indices], static], axis=1)
        receivers = jnp.broadcast_to(nodes[:, None, :], (n_agents, n_slots, node_dim))
        inputs = jnp.concatenate([graph.edge_features, graph.sender_types, senders,
                                  receivers], axis=-1)
        messages = apply_mlp(p["message"], inputs)
        logits = apply_mlp(p["gate"], messages, activate_last=False)[..., 0]
        # every agent's goal slot is unmasked, so no row is all -inf
        logits = jnp.where(graph.edge_mask, logits, -jnp.inf)
        weights = jnp.where(graph.edge_mask, jax.nn.softmax(logits, axis=1), 0.0)
        pooled = jnp.sum(weights[..., None] * messages, axis=1)
        nodes = apply_mlp(p["update"], pooled)
    return nodes
