"""Pictures of a scene or a run: PNG, SVG or PDF through matplotlib, an animated GIF through Pillow.

Figures are built with matplotlib.figure.Figure, never pyplot, so no window or global backend
state is involved; saving picks the Agg renderer (or the SVG / PDF one) by format.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle

from mastl_cli.dsl.spec import Ball, Box, Diamond, Region
from mastl_cli.errors import InputFileError
from mastl_cli.io.atomic import atomic_output
from mastl_cli.io.scene import Obstacles, RunLog, agent_colors

STILL_FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}
GIF_SUFFIX = ".gif"
MAX_GIF_FRAMES = 150
GIF_FRAMES_PER_SECOND = 15
GIF_DPI = 80
FIGURE_INCHES = 6.0

_REGION_COLOR = "#3aa655"
_OBSTACLE_COLOR = "#404040"


def render_scene(out_path: str | Path, *, regions, obstacles, waypoints, starts,
                 area_size: float, trajectories=None, agent_radius: float = 0.05,
                 title: str = "") -> None:
    """Draw the scene, and the agents' paths if given, to `out_path`; its suffix picks the format.

    obstacles: (centers [M, 2], half_sizes [M, 2], angles [M]); waypoints: [N, T + 1, 2];
    starts: [N, 2]; trajectories: [S, N, 2]. A `.gif` animates the agents along trajectories.
    """
    out_path = Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix != GIF_SUFFIX and suffix not in STILL_FORMATS:
        raise InputFileError(f"cannot render to {out_path}: the file name must end in "
                             f"{', '.join(STILL_FORMATS)} or {GIF_SUFFIX}")
    if suffix == GIF_SUFFIX and trajectories is None:
        raise InputFileError(f"cannot animate {out_path}: there are no trajectories to show, "
                             f"so render a still picture ({', '.join(STILL_FORMATS)}) instead")
    waypoints = np.asarray(waypoints, dtype=np.float64)
    starts = np.asarray(starts, dtype=np.float64)
    colors = agent_colors(len(starts))
    # Fixed margins, not a layout engine: a layout engine redoes its work on every GIF frame.
    figure = Figure(figsize=(FIGURE_INCHES, FIGURE_INCHES))
    figure.subplots_adjust(left=0.09, right=0.97, bottom=0.07, top=0.93)
    axes = figure.add_subplot()
    _draw_scene(axes, regions, Obstacles.of(*obstacles), waypoints, starts, area_size, colors)
    if title:
        axes.set_title(title)
    if trajectories is None:
        _save_still(figure, out_path, suffix)
        return
    trajectories = np.asarray(trajectories, dtype=np.float64)
    if trajectories.ndim != 3 or trajectories.shape[1:] != starts.shape:
        raise ValueError(f"trajectories must be [S, {len(starts)}, 2], got shape "
                         f"{trajectories.shape}")
    # Limits fixed from the whole run, so the view holds still while a GIF plays.
    axes.update_datalim(trajectories.reshape(-1, 2))
    axes.autoscale_view()
    axes.set_autoscale_on(False)
    paths = [axes.plot([], [], "-", color=rgb, linewidth=1.5, zorder=4)[0] for rgb in colors]
    bodies = [axes.add_patch(Circle((0.0, 0.0), agent_radius, facecolor=rgb, edgecolor="black",
                                    linewidth=0.6, zorder=5)) for rgb in colors]

    def show_until(row: int) -> None:
        for agent, (path, body) in enumerate(zip(paths, bodies)):
            path.set_data(trajectories[:row + 1, agent, 0], trajectories[:row + 1, agent, 1])
            body.center = tuple(trajectories[row, agent])

    if suffix == GIF_SUFFIX:
        _save_animation(figure, out_path, show_until, len(trajectories))
    else:
        show_until(len(trajectories) - 1)
        _save_still(figure, out_path, suffix)


def render_run_log(out_path: str | Path, log: RunLog, title: str = "") -> None:
    """The run's scene with every agent's path; a `.gif` plays the run."""
    render_scene(out_path, regions=log.regions, obstacles=log.obstacles,
                 waypoints=log.waypoints, starts=log.positions[0], area_size=log.area_size,
                 trajectories=log.positions, agent_radius=log.agent_radius, title=title)


def gif_frame_rows(n_rows: int) -> np.ndarray:
    """At most MAX_GIF_FRAMES rows, evenly spread, always the first and the last."""
    return np.unique(np.linspace(0, n_rows - 1, min(n_rows, MAX_GIF_FRAMES)).round()
                     .astype(np.int64))


def _draw_scene(axes: Axes, regions, obstacles: Obstacles, waypoints: np.ndarray,
                starts: np.ndarray, area_size: float, colors: np.ndarray) -> None:
    axes.set_aspect("equal")
    axes.add_patch(Rectangle((0.0, 0.0), area_size, area_size, fill=False, edgecolor="#999999",
                             linestyle=":", linewidth=1.0))
    for region in regions:
        axes.add_patch(_region_patch(region))
        axes.text(*region.center, region.name, ha="center", va="center", fontsize=9, zorder=6)
    for corners in obstacles.corners():
        axes.add_patch(Polygon(corners, closed=True, facecolor=_OBSTACLE_COLOR, zorder=2))
    for points, start, rgb in zip(waypoints, starts, colors):
        axes.plot(points[:, 0], points[:, 1], "--o", color=rgb, linewidth=1.0, markersize=4,
                  alpha=0.8, zorder=3)
        axes.plot(*start, "s", color=rgb, markeredgecolor="black", markersize=7, zorder=4)
    axes.autoscale_view()


def _region_patch(region: Region):
    style = dict(facecolor=_REGION_COLOR, edgecolor=_REGION_COLOR, alpha=0.35, zorder=1)
    x, y = region.center
    match region:
        case Box(size=(width, height)):
            return Rectangle((x - width / 2, y - height / 2), width, height, **style)
        case Ball(radius=radius):
            return Circle((x, y), radius, **style)
        case Diamond(radius=radius):
            corners = [(x + radius, y), (x, y + radius), (x - radius, y), (x, y - radius)]
            return Polygon(corners, closed=True, **style)
    raise TypeError(f"not a region: {region!r}")


def _save_still(figure: Figure, out_path: Path, suffix: str) -> None:
    with atomic_output(out_path, "wb") as handle:
        figure.savefig(handle, format=STILL_FORMATS[suffix])


def _save_animation(figure: Figure, out_path: Path, show_until, n_rows: int) -> None:
    # Pillow picks the image format from the file name, and atomic_output's temporary file
    # has none, so the GIF is made in a scratch folder and then copied into place.
    with tempfile.TemporaryDirectory() as scratch:
        scratch_gif = Path(scratch) / "animation.gif"
        writer = PillowWriter(fps=GIF_FRAMES_PER_SECOND)
        with writer.saving(figure, scratch_gif, dpi=GIF_DPI):
            for row in gif_frame_rows(n_rows):
                show_until(int(row))
                writer.grab_frame()
        with atomic_output(out_path, "wb") as handle:
            handle.write(scratch_gif.read_bytes())
