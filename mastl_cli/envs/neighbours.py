"""Each agent's k nearest other agents within a radius, with fixed shapes, jit- and vmap-able.

Two exact searches, chosen statically from the team size by `nearest_neighbours`:

* dense: all N^2 squared distances, then `lax.top_k` over each row. Cheapest for small teams.
* cell list: a uniform grid over [0, area_size]^2 with cells at least `radius` wide, so every
  neighbour within `radius` lies in the agent's 3 x 3 block of cells. Agents are sorted by cell
  and each agent reads `cell_capacity` candidates per cell of its block, i.e. O(N log N) for the
  sort and the lookups plus O(N * 9 * cell_capacity) for the distances and top_k.

The cell list reads the 3 x 3 block as three rows of three cells; a row of cells is contiguous
in the sorted order, so each row is one slice of up to 3 * cell_capacity agents. Candidates are
dropped only when such a row of three cells holds more than 3 * cell_capacity agents, never
when every cell holds at most `cell_capacity`. The default capacity, 32, covers the densest
crowd the envs make: discs of radius 0.05 packed 0.1 apart put about 30 agents into one
0.5 x 0.5 cell (0.5 being the default sensing radius).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs.geometry import squared_norm

DEFAULT_CELL_CAPACITY = 32
# Keeps a within-radius pair from landing two cells apart through rounding of position /
# cell_side, which is off by about cells_per_side * 2^-24 cells in float32.
_CELL_SIDE_MARGIN = 1.001
# Cell ids are int32 row * cells_per_side + column.
_MAX_CELLS_PER_SIDE = 2**15


class Neighbours(NamedTuple):
    """Per agent, slots sorted nearest first; masked slots hold the agent itself and inf."""

    indices: Array  # [N, k] int32
    distances: Array  # [N, k] centre distances; inf where masked
    mask: Array  # [N, k] bool: a different agent strictly closer than the radius


def nearest_neighbours(positions: Array, radius: float, k: int, area_size: float,
                       cell_capacity: int = DEFAULT_CELL_CAPACITY,
                       cell_radius: float | None = None) -> Neighbours:
    """The k nearest other agents of each of `positions` [N, 2] within `radius`.

    `cell_radius` (>= radius; default radius) sizes the cell list's cells. Searches with the
    same positions, k and cell_radius differ only in their last masking step, so under jit
    XLA computes the search once for all of them (the graph, the safety check and the
    detour's agent check share one this way, WorldParams.search_cell_radius).

    The cell list reads 9 * cell_capacity candidates per agent against N for the dense search,
    so it is used once N exceeds that (288 at the default capacity; on CPU, k = 8, 8 agents per
    16 m^2, both take about 1.2 ms at N = 320) and the grid is fine enough that an average cell
    holds at most a quarter of `cell_capacity`: on a coarser grid drops would be likely, and
    the dense search is exact. Ties in distance are broken in whichever order the chosen search
    lists candidates.
    """
    n_agents = positions.shape[0]
    cells_per_side = _cells_per_side(radius, cell_radius, area_size)
    sparse_enough = 4 * n_agents <= cell_capacity * cells_per_side**2
    if n_agents > 9 * cell_capacity and sparse_enough:
        return nearest_neighbours_cell_list(positions, radius, k, area_size, cell_capacity,
                                            cell_radius)
    return nearest_neighbours_dense(positions, radius, k)


def nearest_neighbours_dense(positions: Array, radius: float, k: int) -> Neighbours:
    """Exact search over all N^2 pairs."""
    n_agents = positions.shape[0]
    gaps_sq = squared_norm(positions[None, :, :] - positions[:, None, :])
    gaps_sq = jnp.where(jnp.eye(n_agents, dtype=bool), jnp.inf, gaps_sq)
    nearest_sq, columns = _k_smallest(gaps_sq, k)
    return _within_radius(nearest_sq, columns, radius)


def nearest_neighbours_cell_list(positions: Array, radius: float, k: int, area_size: float,
                                 cell_capacity: int = DEFAULT_CELL_CAPACITY,
                                 cell_radius: float | None = None) -> Neighbours:
    """Search over each agent's 3 x 3 block of grid cells; positions outside the area count as
    in the border cells, which keeps the search exact for them too (clipping never moves two
    points apart). See the module docstring for when candidates are dropped."""
    n_agents = positions.shape[0]
    cells_per_side = _cells_per_side(radius, cell_radius, area_size)
    cell_side = area_size / cells_per_side
    cell_xy = jnp.clip(jnp.floor(positions / cell_side), 0, cells_per_side - 1).astype(jnp.int32)
    column, row = cell_xy[:, 0], cell_xy[:, 1]
    order = jnp.argsort(row * cells_per_side + column)
    sorted_cell_ids = (row * cells_per_side + column)[order]

    block_rows = row[:, None] + jnp.arange(-1, 2)  # [N, 3]
    row_starts = jnp.searchsorted(
        sorted_cell_ids, block_rows * cells_per_side + jnp.maximum(column - 1, 0)[:, None],
        side="left")
    row_ends = jnp.searchsorted(
        sorted_cell_ids,
        block_rows * cells_per_side + jnp.minimum(column + 1, cells_per_side - 1)[:, None],
        side="right")
    row_ends = jnp.where((block_rows >= 0) & (block_rows < cells_per_side), row_ends, row_starts)

    sorted_slots = row_starts[..., None] + jnp.arange(3 * cell_capacity)  # [N, 3, 3C]
    filled = (sorted_slots < row_ends[..., None]).reshape(n_agents, -1)
    sorted_slots = jnp.minimum(sorted_slots, n_agents - 1).reshape(n_agents, -1)
    own_slot = jnp.zeros(n_agents, jnp.int32).at[order].set(jnp.arange(n_agents, dtype=jnp.int32))
    filled &= sorted_slots != own_slot[:, None]
    # Gathering from the sorted positions reads each row of cells as one contiguous slice.
    gaps_sq = squared_norm(positions[order][sorted_slots] - positions[:, None, :])
    nearest_sq, columns = _k_smallest(jnp.where(filled, gaps_sq, jnp.inf), k)
    return _within_radius(nearest_sq, order[jnp.take_along_axis(sorted_slots, columns, axis=1)],
                          radius)


def _cells_per_side(radius: float, cell_radius: float | None, area_size: float) -> int:
    """The search grid's cells per side: cells at least `radius` and `cell_radius` wide."""
    return grid_cells_per_side(radius if cell_radius is None else max(cell_radius, radius),
                               area_size)


def grid_cells_per_side(radius: float, area_size: float) -> int:
    """Cells per side of a grid over [0, area_size]^2 whose cells are at least `radius` wide
    (also the obstacle grid's, envs.obstacle_grid)."""
    return max(1, min(math.floor(area_size / (radius * _CELL_SIDE_MARGIN)), _MAX_CELLS_PER_SIDE))


def _k_smallest(gaps_sq: Array, k: int) -> tuple[Array, Array]:
    """The k smallest entries of each row of `gaps_sq` [N, M] and their columns, ascending."""
    # top_k needs at least k columns; the padding is inf, so never within the radius.
    padding = max(k - gaps_sq.shape[1], 0)
    gaps_sq = jnp.pad(gaps_sq, ((0, 0), (0, padding)), constant_values=jnp.inf)
    if k == 1:  # as top_k's (the first of equal ones), several times cheaper on the CPU
        columns = jnp.argmin(gaps_sq, axis=1)[:, None]
        return jnp.take_along_axis(gaps_sq, columns, axis=1), columns
    negative_gaps_sq, columns = jax.lax.top_k(-gaps_sq, k)
    return -negative_gaps_sq, columns


def _within_radius(nearest_sq: Array, indices: Array, radius: float) -> Neighbours:
    mask = nearest_sq < radius**2
    self_index = jnp.arange(nearest_sq.shape[0])[:, None]
    # sqrt has an infinite derivative at 0 (agents on top of each other): keep gradients finite.
    positive = mask & (nearest_sq > 0)
    distances = jnp.where(positive, jnp.sqrt(jnp.where(positive, nearest_sq, 1.0)), 0.0)
    return Neighbours(indices=jnp.where(mask, indices, self_index).astype(jnp.int32),
                      distances=jnp.where(mask, distances, jnp.inf), mask=mask)
