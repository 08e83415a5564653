"""Pictures of scenes and runs: real PNG / SVG / PDF / GIF files, written atomically."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from mastl_cli.dsl.spec import Ball, Box, Diamond
from mastl_cli.errors import InputFileError
from mastl_cli.io import render
from mastl_cli.io.render import MAX_GIF_FRAMES, gif_frame_rows, render_run_log, render_scene
from mastl_cli.io.scene import Obstacles, RunLog

REGIONS = (Box("home", (0.6, 0.6), (0.8, 0.6)), Ball("pond", (2.0, 2.0), 0.5),
           Diamond("gem", (3.2, 1.0), 0.4))
OBSTACLES = Obstacles.of([[1.2, 3.0], [3.0, 3.0]], [[0.3, 0.1], [0.2, 0.2]], [0.4, 0.0])


def scene(**changes) -> dict:
    """Two agents, three waypoints each, in a 4 x 4 area."""
    waypoints = np.array([[[0.5, 0.5], [2.0, 1.2], [3.5, 3.5]],
                          [[3.5, 0.5], [2.5, 2.8], [0.5, 3.5]]])
    return {"regions": REGIONS, "obstacles": OBSTACLES, "waypoints": waypoints,
            "starts": waypoints[:, 0], "area_size": 4.0, **changes}


def trajectories(n_rows: int) -> np.ndarray:
    """[S, 2, 2]: each agent along its waypoints, piecewise linear."""
    waypoints = scene()["waypoints"]
    progress = np.linspace(0.0, 2.0, n_rows)
    return np.stack([np.stack([np.interp(progress, [0, 1, 2], path[:, axis])
                               for axis in range(2)], axis=-1) for path in waypoints], axis=1)


def pixels(path) -> np.ndarray:
    with Image.open(path) as image:
        assert image.format == "PNG"
        return np.asarray(image.convert("RGB"))


def test_png_is_a_real_non_blank_picture(tmp_path):
    path = tmp_path / "scene.png"
    render_scene(path, **scene(), title="two agents")
    image = pixels(path)
    assert path.stat().st_size > 5_000
    assert image.shape[0] > 300 and image.shape[1] > 300
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 20
    assert (image < 100).all(axis=-1).any()  # dark obstacles are drawn


def test_regions_trajectories_and_obstacles_change_the_picture(tmp_path):
    render_scene(tmp_path / "plain.png", **scene(regions=(), obstacles=Obstacles.none()))
    render_scene(tmp_path / "regions.png", **scene(obstacles=Obstacles.none()))
    render_scene(tmp_path / "full.png", **scene())
    render_scene(tmp_path / "run.png", **scene(), trajectories=trajectories(40))
    images = [pixels(tmp_path / f"{name}.png") for name in ("plain", "regions", "full", "run")]
    for before, after in zip(images, images[1:]):
        assert before.shape == after.shape
        assert (before != after).any(axis=-1).sum() > 200


def test_region_colour_is_drawn(tmp_path):
    render_scene(tmp_path / "plain.png", **scene(regions=()))
    render_scene(tmp_path / "regions.png", **scene())

    def greenish(image: np.ndarray) -> int:
        red, green, blue = np.moveaxis(image.astype(np.int64), -1, 0)
        return int(((green > red + 20) & (green > blue + 20)).sum())

    plain, with_regions = (greenish(pixels(tmp_path / f"{name}.png"))
                           for name in ("plain", "regions"))
    assert with_regions > plain + 5_000


@pytest.mark.parametrize("suffix, magic", [(".svg", b"<?xml"), (".pdf", b"%PDF"),
                                           (".PNG", b"\x89PNG")])
def test_other_still_formats_by_suffix(tmp_path, suffix, magic):
    path = tmp_path / f"scene{suffix}"
    render_scene(path, **scene(), trajectories=trajectories(10))
    assert path.read_bytes().startswith(magic)


def test_gif_animates_the_agents(tmp_path):
    path = tmp_path / "run.gif"
    render_scene(path, **scene(), trajectories=trajectories(12))
    with Image.open(path) as image:
        assert image.format == "GIF"
        assert image.n_frames == 12
        image.seek(0)
        first = np.asarray(image.convert("RGB"))
        image.seek(image.n_frames - 1)
        last = np.asarray(image.convert("RGB"))
    assert (first != last).any()


def test_gif_frames_are_capped():
    rows = gif_frame_rows(10_000)
    assert len(rows) == MAX_GIF_FRAMES
    assert rows[0] == 0 and rows[-1] == 9_999 and (np.diff(rows) > 0).all()
    assert list(gif_frame_rows(5)) == [0, 1, 2, 3, 4]
    assert list(gif_frame_rows(1)) == [0]


def test_render_run_log(tmp_path):
    paths = trajectories(30)
    log = RunLog(env="si", dt=0.03, agent_radius=0.05, area_size=4.0, state_names=("x", "y"),
                 states=paths, waypoint_index=np.ones((30, 2), dtype=int),
                 waypoints=scene()["waypoints"], regions=REGIONS, obstacles=OBSTACLES)
    render_run_log(tmp_path / "run.png", log, title="si")
    assert pixels(tmp_path / "run.png").size > 0


@pytest.mark.parametrize("name", ["scene.jpg", "scene", "scene.mcap"])
def test_unsupported_suffix(tmp_path, name):
    with pytest.raises(InputFileError, match="must end in") as caught:
        render_scene(tmp_path / name, **scene())
    assert "\n" not in str(caught.value)
    assert list(tmp_path.iterdir()) == []


def test_gif_needs_trajectories(tmp_path):
    with pytest.raises(InputFileError, match="no trajectories"):
        render_scene(tmp_path / "scene.gif", **scene())
    assert list(tmp_path.iterdir()) == []


def test_missing_folder(tmp_path):
    with pytest.raises(InputFileError, match="does not exist"):
        render_scene(tmp_path / "nowhere" / "scene.png", **scene())


def test_failed_save_leaves_no_file(tmp_path, monkeypatch):
    target = tmp_path / "scene.png"
    target.write_bytes(b"old")

    def broken_savefig(self, *args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(Figure, "savefig", broken_savefig)
    with pytest.raises(RuntimeError):
        render_scene(target, **scene())
    with pytest.raises(RuntimeError):
        render_scene(tmp_path / "new.svg", **scene())
    assert [path.name for path in tmp_path.iterdir()] == ["scene.png"]
    assert target.read_bytes() == b"old"


def test_failed_gif_leaves_no_file(tmp_path, monkeypatch):
    def broken_finish(self):
        raise RuntimeError("disk full")

    monkeypatch.setattr(render.PillowWriter, "finish", broken_finish)
    with pytest.raises(RuntimeError):
        render_scene(tmp_path / "run.gif", **scene(), trajectories=trajectories(3))
    assert list(tmp_path.iterdir()) == []
