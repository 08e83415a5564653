"""Obstacles binned into a uniform grid once per episode, so LiDAR and obstacle distances of an
agent test only the obstacles near it: O(N) per step instead of O(N M).

The grid covers [0, area_size]^2 with cells at least the sensing radius wide (positions and
obstacle extents outside the area count in the border cells, as in `envs.neighbours`), so
every obstacle within the sensing radius of an agent overlaps the agent's 3 x 3 block of
cells. Each obstacle is listed in every cell its bounding box overlaps. A second table lists
in each cell every obstacle within the sensing radius plus REACH_MARGIN of some point of the
cell (its bounding box grown by that much overlaps the cell): LiDAR and the detour look up the
agent's own cell there, a fraction of the blocks' listings (1024 agents and obstacles: 16
against 72 for LiDAR's 3 x 3 block, 200 for the detour's 5 x 5). The tables
have a fixed capacity per cell, chosen by `attach_obstacle_grid` from the scenes themselves
(the fullest cell, rounded up to a power of two, so that scenes of similar density share one
compiled shape): no cell ever overflows and the scans equal the dense path's.
`build_obstacle_grid` with a smaller capacity than a cell needs keeps the first `capacity`
and reports `overflow`.
"""

from __future__ import annotations

from functools import partial
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from mastl_cli.envs.neighbours import grid_cells_per_side
from mastl_cli.envs.obstacles import obstacle_corners

if TYPE_CHECKING:  # world imports this module for EnvState's field
    from mastl_cli.envs.world import EnvState, WorldParams

# Below this many obstacles the dense path is as cheap as the grid's 3 x 3 x capacity lookups.
GRID_MIN_OBSTACLES = 64
# Metres beyond the sensing radius the reach table covers: the detour checks its paths (within
# the sensing radius) for obstacles nearer than its clearance (0.2 m by default).
REACH_MARGIN = 0.2


class ObstacleGrid(NamedTuple):
    """Obstacle indices per cell; cells_per_side and capacity are the table's static shape."""

    cell_obstacles: Array  # [cells_per_side, cells_per_side, capacity] int32, M where empty
    cell_side: Array  # float scalar
    overflow: Array  # bool scalar: some cell lists more obstacles than its table's capacity
    # [cells_per_side, cells_per_side, reach_capacity] int32, M where empty: the obstacles
    # within the sensing radius of the cell
    reach_obstacles: Array


def _covered_cells(corners: Array, cell_side: Array, n_cells: int, grow: float = 0.0
                   ) -> tuple[Array, Array]:
    """(low [M, 2], high [M, 2]) cell coordinates of each obstacle's bounding box grown by
    `grow`, clipped (clipping keeps every point of the box in a cell between the two)."""
    low = jnp.floor((jnp.min(corners, axis=1) - grow) / cell_side)
    high = jnp.floor((jnp.max(corners, axis=1) + grow) / cell_side)
    clip = lambda c: jnp.clip(c, 0, n_cells - 1).astype(jnp.int32)
    return clip(low), clip(high)


def cell_counts(corners: Array, area_size: float, sensing_radius: float, grow: float = 0.0
                ) -> Array:
    """[cells_per_side^2] obstacles listed per cell, for corners [M, 4, 2] (bounding boxes
    grown by `grow`: sensing_radius for the reach table)."""
    n_cells = grid_cells_per_side(sensing_radius, area_size)
    cell_side = area_size / n_cells
    low, high = _covered_cells(corners, jnp.asarray(cell_side), n_cells, grow)
    columns = jnp.arange(n_cells)
    in_x = (columns[None, :] >= low[:, :1]) & (columns[None, :] <= high[:, :1])  # [M, n]
    in_y = (columns[None, :] >= low[:, 1:]) & (columns[None, :] <= high[:, 1:])
    return jnp.sum(in_y[:, :, None] & in_x[:, None, :], axis=0).reshape(-1)


def build_obstacle_grid(corners: Array, area_size: float, sensing_radius: float, span: int,
                        capacity: int, reach_span: int | None = None,
                        reach_capacity: int | None = None) -> ObstacleGrid:
    """The grid of obstacles with corners [M, 4, 2], each overlapping at most `span` cells along
    an axis (`reach_span` grown by the sensing radius; more are left out), `capacity` and
    `reach_capacity` (None: the same as the cell table's) per cell. Jit-able (all arguments but
    `corners` static)."""
    n_cells = grid_cells_per_side(sensing_radius, area_size)
    cell_side = jnp.asarray(area_size / n_cells, corners.dtype)
    cells, overflow = _bin(*_covered_cells(corners, cell_side, n_cells), n_cells, span, capacity)
    reach, reach_overflow = _bin(*_covered_cells(corners, cell_side, n_cells,
                                                 sensing_radius + REACH_MARGIN),
                                 n_cells, reach_span or span, reach_capacity or capacity)
    return ObstacleGrid(cells, cell_side, overflow | reach_overflow, reach)


def _bin(low: Array, high: Array, n_cells: int, span: int, capacity: int
         ) -> tuple[Array, Array]:
    """([n_cells, n_cells, capacity] table of the obstacles whose cell ranges [low, high]
    cover each cell, M where empty; whether a cell held more than `capacity`)."""
    n_obstacles = low.shape[0]
    span = min(span, n_cells)
    offsets = jnp.arange(span)
    xs = low[:, :1] + offsets[None, :]  # [M, span]
    ys = low[:, 1:] + offsets[None, :]
    valid = ((xs <= high[:, :1])[:, None, :] & (ys <= high[:, 1:])[:, :, None])  # [M, sy, sx]
    cell_ids = jnp.where(valid, ys[:, :, None] * n_cells + xs[:, None, :], n_cells**2)
    owners = jnp.broadcast_to(jnp.arange(n_obstacles)[:, None, None], cell_ids.shape)
    cell_ids, owners = cell_ids.reshape(-1), owners.reshape(-1)
    order = jnp.argsort(cell_ids, stable=True)
    sorted_ids, sorted_owners = cell_ids[order], owners[order]
    starts = jnp.searchsorted(sorted_ids, jnp.arange(n_cells**2), side="left")
    ends = jnp.searchsorted(sorted_ids, jnp.arange(n_cells**2), side="right")
    slots = starts[:, None] + jnp.arange(capacity)[None, :]
    filled = slots < ends[:, None]
    table = jnp.where(filled, sorted_owners[jnp.minimum(slots, sorted_owners.shape[0] - 1)],
                      n_obstacles)
    return (table.reshape(n_cells, n_cells, capacity).astype(jnp.int32),
            jnp.any(ends - starts > capacity))


def first_cells(grid: ObstacleGrid, corners: Array) -> Array:
    """[M, 2] int32 (column, row): the first cell each obstacle (corners [M, 4, 2]) is listed
    in, i.e. its bounding box's lowest cell, clipped to the grid as in the table."""
    low, _ = _covered_cells(corners, grid.cell_side, grid.cell_obstacles.shape[0])
    return low


def nearby_obstacles(grid: ObstacleGrid, positions: Array, n_obstacles: int,
                     first_cell: Array | None = None, reach_cells: int = 1
                     ) -> tuple[Array, Array]:
    """(indices [N, B^2 capacity], mask) of the obstacles listed in each position's B x B block
    of cells, B = 2 reach_cells + 1 (masked slots hold index 0): every obstacle within
    reach_cells cell sides of the position is among them. An obstacle listed in several
    cells of the block appears once per cell, or, given `first_cell` (first_cells), once: in
    the first cell of the block that lists it (the block's cells that list an obstacle are
    those its bounding box covers)."""
    n_cells = grid.cell_obstacles.shape[0]
    cell = jnp.clip(jnp.floor(positions / grid.cell_side), 0, n_cells - 1).astype(jnp.int32)
    steps = jnp.arange(-reach_cells, reach_cells + 1)
    xs = cell[:, :1] + steps[None, :]  # [N, B]
    ys = cell[:, 1:] + steps[None, :]
    inside = ((xs >= 0) & (xs < n_cells))[:, None, :] & ((ys >= 0) & (ys < n_cells))[:, :, None]
    listed = grid.cell_obstacles[jnp.clip(ys, 0, n_cells - 1)[:, :, None],
                                 jnp.clip(xs, 0, n_cells - 1)[:, None, :]]  # [N, B, B, C]
    mask = inside[..., None] & (listed < n_obstacles)
    if first_cell is not None:
        low = first_cell[jnp.where(mask, listed, 0)]  # [N, B, B, C, 2]
        first_x = jnp.maximum(low[..., 0], jnp.maximum(xs[:, 0], 0)[:, None, None, None])
        first_y = jnp.maximum(low[..., 1], jnp.maximum(ys[:, 0], 0)[:, None, None, None])
        mask &= (first_x == xs[:, None, :, None]) & (first_y == ys[:, :, None, None])
    flat = lambda x: x.reshape(x.shape[0], -1)
    return flat(jnp.where(mask, listed, 0)), flat(mask)


def obstacles_in_reach(grid: ObstacleGrid, positions: Array, n_obstacles: int
                       ) -> tuple[Array, Array]:
    """(indices [N, reach_capacity], mask) of the obstacles the reach table lists in each
    position's cell, each once (masked slots hold index 0): every obstacle within the sensing
    radius plus REACH_MARGIN of the position is among them."""
    n_cells = grid.cell_obstacles.shape[0]
    cell = jnp.clip(jnp.floor(positions / grid.cell_side), 0, n_cells - 1).astype(jnp.int32)
    listed = grid.reach_obstacles[cell[:, 1], cell[:, 0]]  # [N, C]
    mask = listed < n_obstacles
    return jnp.where(mask, listed, 0), mask


def attach_obstacle_grid(states: EnvState, params: WorldParams) -> EnvState:
    """Host-side, once per episode: `states` (one or a batch) with their obstacles binned, sized
    from the scenes themselves (span and capacity) so that nothing is left out. Scenes with
    fewer than GRID_MIN_OBSTACLES obstacles are returned as they are."""
    obstacles = states.obstacles
    n_obstacles = obstacles.centers.shape[-2]
    if n_obstacles < GRID_MIN_OBSTACLES:
        return states
    batch = obstacles.centers.shape[:-2]
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[len(batch):]), obstacles)
    corners = jax.vmap(obstacle_corners)(flat)  # [B, M, 4, 2]
    area, radius = params.area_size, params.sensing_radius
    power_of_two = lambda count: max(4, 1 << max(int(count) - 1, 0).bit_length())
    counts, span = _scene_sizes(corners, area, radius, 0.0)
    reach_counts, reach_span = _scene_sizes(corners, area, radius, radius + REACH_MARGIN)
    grid = _build_batch(corners, area, radius, int(span), power_of_two(counts),
                        int(reach_span), power_of_two(reach_counts))
    grid = jax.tree.map(lambda x: x.reshape(batch + x.shape[1:]), grid)
    return states._replace(obstacle_grid=grid)


@partial(jax.jit, static_argnums=(1, 2, 3))
def _scene_sizes(corners: Array, area_size: float, sensing_radius: float, grow: float
                 ) -> tuple[Array, Array]:
    """(the fullest cell's count, the most cells a bounding box grown by `grow` spans along an
    axis) over a batch of corners [B, M, 4, 2]."""
    n_cells = grid_cells_per_side(sensing_radius, area_size)
    low, high = _covered_cells(corners.reshape(-1, 4, 2), jnp.asarray(area_size / n_cells),
                               n_cells, grow)
    counts = jax.vmap(lambda c: cell_counts(c, area_size, sensing_radius, grow))(corners)
    return jnp.max(counts), jnp.max(high - low) + 1


@partial(jax.jit, static_argnums=(1, 2, 3, 4, 5, 6))
def _build_batch(corners: Array, area_size: float, sensing_radius: float, span: int,
                 capacity: int, reach_span: int, reach_capacity: int) -> ObstacleGrid:
    return jax.vmap(lambda c: build_obstacle_grid(c, area_size, sensing_radius, span,
                                                  capacity, reach_span, reach_capacity)
                    )(corners)
