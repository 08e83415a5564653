"""The graph each agent sees, with fixed shapes for every env.

Each agent is a receiver with K + 1 + n_rays incoming edge slots in a fixed order:
[K nearest neighbours within the sensing radius | its own goal | n_rays LiDAR hits]; a scene
without obstacles has no LiDAR slots. A GNN
attends over axis 1 of `edge_features`, masking with `edge_mask`, so its cost is linear in N.
Large teams find their K nearest through a cell list, so building the graph is linear in N too
(see `mastl_cli.envs.neighbours`).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs.lidar import lidar_scan
from mastl_cli.envs.neighbours import nearest_neighbours
from mastl_cli.envs.world import EnvState, WorldParams

AGENT, GOAL, LIDAR_HIT = 0, 1, 2
N_NODE_TYPES = 3


class Graph(NamedTuple):
    """Incoming edges per receiving agent in slot order [neighbours | goal | LiDAR hits]."""

    edge_features: Array  # [N, K+1+n_rays, E] sender embedding - receiver embedding; 0 if masked
    edge_mask: Array  # [N, K+1+n_rays] bool
    sender_types: Array  # [N, K+1+n_rays, N_NODE_TYPES] one-hot of AGENT, GOAL, LIDAR_HIT
    neighbour_indices: Array  # [N, K] sending agent; the receiver itself in masked slots
    lidar_hits: Array  # [N, n_rays, 2] hit points (at the sensing radius where nothing is hit)

    @property
    def neighbour_features(self) -> Array:
        return self.edge_features[:, : self._n_neighbours]

    @property
    def neighbour_mask(self) -> Array:
        return self.edge_mask[:, : self._n_neighbours]

    @property
    def goal_features(self) -> Array:
        return self.edge_features[:, self._n_neighbours]

    @property
    def lidar_features(self) -> Array:
        return self.edge_features[:, self._n_neighbours + 1:]

    @property
    def lidar_mask(self) -> Array:
        return self.edge_mask[:, self._n_neighbours + 1:]

    @property
    def _n_neighbours(self) -> int:
        return self.neighbour_indices.shape[-1]

    def with_neighbour_slots(self, k: int) -> Graph:
        """The same graph with only the first k neighbour slots. Neighbours are sorted nearest
        first and masked beyond the sensing radius, so where no agent has more than k, only
        masked slots go, and a GNN (which gives masked slots no weight) gives the same
        output for less work."""
        n = self._n_neighbours
        if k >= n:
            return self
        keep = lambda a: jnp.concatenate([a[:, :k], a[:, n:]], axis=1)
        return Graph(edge_features=keep(self.edge_features), edge_mask=keep(self.edge_mask),
                     sender_types=keep(self.sender_types),
                     neighbour_indices=self.neighbour_indices[:, :k],
                     lidar_hits=self.lidar_hits)


def build_graph(state: EnvState, params: WorldParams,
                edge_embedding: Callable[[Array], Array],
                frozen_neighbours: bool = False) -> Graph:
    """Graph of `state`; edge features are differences of `edge_embedding(agents)` rows [N, E].

    Goals and LiDAR hits are static points: their embedding is [x, y, 0, ...], i.e. the state of
    a node at that position with zero velocity. With `frozen_neighbours` the senders'
    embeddings are constants to autodiff, so every agent's edges vary with its own state only:
    one backward pass through a one-layer GNN then gives each agent's derivative of its own
    output (the diagonal blocks of the Jacobian) instead of N passes.
    """
    agents = state.agents
    n_agents = agents.shape[0]
    n_neighbours = params.max_neighbours
    positions = agents[:, :2]
    receiver = edge_embedding(agents)
    edge_dim = receiver.shape[1]
    neighbours = nearest_neighbours(positions, params.sensing_radius, n_neighbours,
                                    params.area_size, cell_radius=params.search_cell_radius)
    senders = jax.lax.stop_gradient(receiver) if frozen_neighbours else receiver
    neighbour_features = senders[neighbours.indices] - receiver[:, None, :]

    goal_features = _static_point_embedding(state.goals, edge_dim) - receiver

    # without obstacles every LiDAR slot would be masked: leave them out (the GNN shares its
    # weights over slots and gives masked ones no weight, so its output is the same)
    n_rays = params.n_rays if state.obstacles.centers.shape[0] else 0
    scan = lidar_scan(positions, state.obstacles, n_rays, params.sensing_radius,
                      state.obstacle_grid)
    lidar_features = (_static_point_embedding(scan.hit_points, edge_dim)
                      - receiver[:, None, :])
    lidar_mask = scan.distances < params.sensing_radius

    edge_features = jnp.concatenate(
        [neighbour_features, goal_features[:, None, :], lidar_features], axis=1)
    edge_mask = jnp.concatenate(
        [neighbours.mask, jnp.ones((n_agents, 1), dtype=bool), lidar_mask], axis=1)
    slot_types = jnp.array([AGENT] * n_neighbours + [GOAL] + [LIDAR_HIT] * n_rays)
    sender_types = jnp.broadcast_to(jax.nn.one_hot(slot_types, N_NODE_TYPES, dtype=agents.dtype),
                                    (n_agents, slot_types.shape[0], N_NODE_TYPES))
    return Graph(edge_features=jnp.where(edge_mask[..., None], edge_features, 0.0),
                 edge_mask=edge_mask, sender_types=sender_types,
                 neighbour_indices=neighbours.indices,
                 lidar_hits=scan.hit_points)


def _static_point_embedding(points: Array, edge_dim: int) -> Array:
    zeros = jnp.zeros(points.shape[:-1] + (edge_dim - 2,), dtype=points.dtype)
    return jnp.concatenate([points, zeros], axis=-1)
