"""A closed-loop run as an MCAP file that Foxglove opens as it is, and reads back exactly.

Scene topics carry `foxglove.SceneUpdate` JSON (Foxglove picks its 3D panel by schema name);
/metrics is flat numbers for the Plot panel; /mastl/states holds the full state of every agent
at each published step, and the "mastl.scene" metadata record the static scene, so that
`read_run_mcap` needs nothing but the file.
"""

from __future__ import annotations

import io
import json
import math
import struct
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import MCAP0_MAGIC, Writer

from mastl_cli import __version__
from mastl_cli.dsl.spec import Ball, Box, Diamond, Region
from mastl_cli.errors import InputFileError, read_user_file
from mastl_cli.io.atomic import atomic_output
from mastl_cli.io.scene import Obstacles, RunLog, agent_colors

FORMAT_VERSION = "1"
FRAME_ID = "world"
SCENE_UPDATE_SCHEMA_NAME = "foxglove.SceneUpdate"
METRICS_SCHEMA_NAME = "mastl.Metrics"
STATES_SCHEMA_NAME = "mastl.AgentStates"
RUN_METADATA_NAME = "mastl"
SCENE_METADATA_NAME = "mastl.scene"
AGENTS_TOPIC = "/agents"
TRAILS_TOPIC = "/trails"
REGIONS_TOPIC = "/regions"
OBSTACLES_TOPIC = "/obstacles"
WAYPOINTS_TOPIC = "/waypoints"
METRICS_TOPIC = "/metrics"
STATES_TOPIC = "/mastl/states"
MAX_TRAIL_POINTS = 200

_FLAT_THICKNESS = 0.01
_OBSTACLE_HEIGHT = 0.2
_WAYPOINT_DIAMETER = 0.06
_LINE_THICKNESS = 0.015
_FINISHED_GREY = (0.6, 0.6, 0.6)
_REGION_COLOR = (0.2, 0.7, 0.3)
_OBSTACLE_COLOR = (0.25, 0.25, 0.25)


# ---------------------------------------------------------------- JSON schemas (our own subset)
def _object(title: str, **properties) -> dict:
    return {"title": title, "type": "object", "properties": properties}


def _array(items: dict) -> dict:
    return {"type": "array", "items": items}


def _enum(*values: int) -> dict:
    return {"type": "integer", "enum": list(values)}


_NUMBER = {"type": "number"}
_STRING = {"type": "string"}
_BOOLEAN = {"type": "boolean"}
_NSEC = {"type": "integer", "minimum": 0, "maximum": 999_999_999}
_TIME = _object("time", sec={"type": "integer", "minimum": 0}, nsec=_NSEC)
_DURATION = _object("duration", sec={"type": "integer"}, nsec=_NSEC)
_VECTOR3 = _object("foxglove.Vector3", x=_NUMBER, y=_NUMBER, z=_NUMBER)
_POSE = _object("foxglove.Pose", position=_VECTOR3,
                orientation=_object("foxglove.Quaternion", x=_NUMBER, y=_NUMBER, z=_NUMBER,
                                    w=_NUMBER))
_COLOR = _object("foxglove.Color", r=_NUMBER, g=_NUMBER, b=_NUMBER, a=_NUMBER)
# Schemas are written out in full (no $ref) because Foxglove's schema reader resolves none.
SCENE_UPDATE_SCHEMA = _object(
    SCENE_UPDATE_SCHEMA_NAME,
    deletions=_array(_object("foxglove.SceneEntityDeletion", timestamp=_TIME, type=_enum(0, 1),
                             id=_STRING)),
    entities=_array(_object(
        "foxglove.SceneEntity",
        timestamp=_TIME, frame_id=_STRING, id=_STRING, lifetime=_DURATION,
        frame_locked=_BOOLEAN,
        metadata=_array(_object("foxglove.KeyValuePair", key=_STRING, value=_STRING)),
        arrows=_array(_object("foxglove.ArrowPrimitive", pose=_POSE, shaft_length=_NUMBER,
                              shaft_diameter=_NUMBER, head_length=_NUMBER,
                              head_diameter=_NUMBER, color=_COLOR)),
        cubes=_array(_object("foxglove.CubePrimitive", pose=_POSE, size=_VECTOR3, color=_COLOR)),
        spheres=_array(_object("foxglove.SpherePrimitive", pose=_POSE, size=_VECTOR3,
                               color=_COLOR)),
        cylinders=_array(_object("foxglove.CylinderPrimitive", pose=_POSE, size=_VECTOR3,
                                 bottom_scale=_NUMBER, top_scale=_NUMBER, color=_COLOR)),
        lines=_array(_object("foxglove.LinePrimitive", type=_enum(0, 1, 2), pose=_POSE,
                             thickness=_NUMBER, scale_invariant=_BOOLEAN,
                             points=_array(_VECTOR3), color=_COLOR, colors=_array(_COLOR),
                             indices=_array({"type": "integer", "minimum": 0}))),
        texts=_array(_object("foxglove.TextPrimitive", pose=_POSE, billboard=_BOOLEAN,
                             font_size=_NUMBER, scale_invariant=_BOOLEAN, color=_COLOR,
                             text=_STRING)),
    )),
)
STATES_SCHEMA = _object(
    STATES_SCHEMA_NAME, timestamp=_TIME, step={"type": "integer", "minimum": 0},
    states=_array(_array(_NUMBER)), waypoint_index=_array({"type": "integer"}))


def metrics_schema(metric_names) -> dict:
    """One number per series; null where a value is not finite (JSON has no inf or NaN)."""
    series = {name: {"type": ["number", "null"]} for name in metric_names}
    return _object(METRICS_SCHEMA_NAME, timestamp=_TIME, step={"type": "integer", "minimum": 0},
                   **series)


# ---------------------------------------------------------------- message pieces
def _nanoseconds(step: int, dt: float) -> int:
    return round(step * dt * 1e9)


def _time(nanoseconds: int) -> dict:
    return {"sec": nanoseconds // 1_000_000_000, "nsec": nanoseconds % 1_000_000_000}


def _vector(x, y, z=0.0) -> dict:
    # Display geometry to 0.1 mm keeps the JSON short; /mastl/states keeps the exact values.
    return {"x": round(float(x), 4), "y": round(float(y), 4), "z": round(float(z), 4)}


def _pose(x, y, z=0.0, yaw=0.0) -> dict:
    half = float(yaw) / 2
    return {"position": _vector(x, y, z),
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)}}


def _color(rgb, alpha: float = 1.0) -> dict:
    r, g, b = (float(c) for c in rgb)
    return {"r": r, "g": g, "b": b, "a": float(alpha)}


def _flat_points(xy: np.ndarray) -> list[dict]:
    """Vector3s just above the ground, where lines stay visible over the flat regions."""
    return [_vector(x, y, _FLAT_THICKNESS) for x, y in xy]


def _line_strip(points: list[dict], rgb, alpha: float = 1.0) -> dict:
    return {"type": 0, "pose": _pose(0.0, 0.0), "thickness": _LINE_THICKNESS,
            "scale_invariant": False, "points": points,
            "color": _color(rgb, alpha), "colors": [], "indices": []}


def _entity(entity_id: str, nanoseconds: int, *, frame_locked: bool, metadata=(), arrows=(),
            cubes=(), spheres=(), cylinders=(), lines=(), texts=()) -> dict:
    """A SceneEntity that stays until replaced (lifetime 0), with every primitive list set."""
    return {"timestamp": _time(nanoseconds), "frame_id": FRAME_ID, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": frame_locked,
            "metadata": [{"key": key, "value": value} for key, value in metadata],
            "arrows": list(arrows), "cubes": list(cubes), "spheres": list(spheres),
            "cylinders": list(cylinders), "lines": list(lines), "texts": list(texts)}


def _scene_update(entities) -> dict:
    return {"deletions": [], "entities": list(entities)}


# ---------------------------------------------------------------- static scene (published at t=0)
_ROUND_REGION_TYPES = {"ball": Ball, "diamond": Diamond}  # regions given by a centre and a radius


def _region_kind(region: Region) -> str:
    return type(region).__name__.lower()


def _region_entity(region: Region) -> dict:
    x, y = region.center
    color = _color(_REGION_COLOR, 0.35)
    flat = {"pose": _pose(x, y, _FLAT_THICKNESS / 2), "color": color}
    match region:
        case Box(size=(width, height)):
            shapes = {"cubes": [{**flat, "size": _vector(width, height, _FLAT_THICKNESS)}]}
        case Ball(radius=radius):
            shapes = {"cylinders": [{**flat, "size": _vector(2 * radius, 2 * radius,
                                                             _FLAT_THICKNESS),
                                     "bottom_scale": 1.0, "top_scale": 1.0}]}
        case Diamond(radius=radius):
            side = radius * math.sqrt(2)
            shapes = {"cubes": [{"pose": _pose(x, y, _FLAT_THICKNESS / 2, yaw=math.pi / 4),
                                 "size": _vector(side, side, _FLAT_THICKNESS), "color": color}]}
        case _:
            raise TypeError(f"not a region: {region!r}")
    label = {"pose": _pose(x, y, 2 * _FLAT_THICKNESS), "billboard": True, "font_size": 14.0,
             "scale_invariant": True, "color": _color((0.0, 0.0, 0.0)), "text": region.name}
    return _entity(f"region/{region.name}", 0, frame_locked=True,
                   metadata=[("kind", _region_kind(region))], texts=[label], **shapes)


def _obstacles_entity(obstacles: Obstacles) -> dict:
    cubes = [{"pose": _pose(cx, cy, _OBSTACLE_HEIGHT / 2, yaw=angle),
              "size": _vector(2 * hx, 2 * hy, _OBSTACLE_HEIGHT), "color": _color(_OBSTACLE_COLOR)}
             for (cx, cy), (hx, hy), angle in zip(*obstacles)]
    return _entity("obstacles", 0, frame_locked=True, cubes=cubes)


def _waypoint_entities(waypoints: np.ndarray, colors: np.ndarray) -> list[dict]:
    size = _vector(_WAYPOINT_DIAMETER, _WAYPOINT_DIAMETER, _WAYPOINT_DIAMETER)
    return [_entity(f"agent/{agent}/waypoints", 0, frame_locked=True,
                    spheres=[{"pose": _pose(x, y, _WAYPOINT_DIAMETER / 2), "size": size,
                              "color": _color(rgb, 0.8)} for x, y in points],
                    lines=[_line_strip(_flat_points(points), rgb, 0.5)])
            for agent, (points, rgb) in enumerate(zip(waypoints, colors))]


# ---------------------------------------------------------------- per-frame messages
def _agents_update(log: RunLog, row: int, nanoseconds: int, colors: np.ndarray) -> dict:
    radius = log.agent_radius
    shown = [(_FINISHED_GREY, 0.6) if done else (rgb, 1.0)
             for rgb, done in zip(colors, log.finished[row])]
    positions = log.positions[row]
    spheres = [{"pose": _pose(x, y, radius), "size": _vector(2 * radius, 2 * radius, 2 * radius),
                "color": _color(rgb, alpha)} for (x, y), (rgb, alpha) in zip(positions, shown)]
    arrows = []
    if "theta" in log.state_names:
        headings = log.states[row, :, log.state_names.index("theta")]
        arrows = [{"pose": _pose(x, y, radius, yaw=theta), "shaft_length": 1.5 * radius,
                   "shaft_diameter": 0.3 * radius, "head_length": 0.8 * radius,
                   "head_diameter": 0.6 * radius, "color": _color(rgb, alpha)}
                  for (x, y), theta, (rgb, alpha) in zip(positions, headings, shown)]
    return _scene_update([_entity("agents", nanoseconds, frame_locked=False, spheres=spheres,
                                  arrows=arrows)])


def trail_stride(n_rows: int) -> int:
    """Row spacing of trail points, so that no trail has more than MAX_TRAIL_POINTS."""
    return max(1, math.ceil((n_rows - 1) / (MAX_TRAIL_POINTS - 1)))


def _trails_update(trail_points: list[list[dict]], row: int, stride: int, nanoseconds: int,
                   colors: np.ndarray) -> dict:
    # A fixed stride, not an even thinning of each prefix, keeps old trail points still as the
    # trail grows; the current row is always the last point.
    rows = [*range(0, row, stride), row]
    lines = [_line_strip([points[r] for r in rows], rgb, 0.8)
             for points, rgb in zip(trail_points, colors)]
    return _scene_update([_entity("trails", nanoseconds, frame_locked=False, lines=lines)])


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def published_rows(n_rows: int, every: int) -> list[int]:
    """Every `every`-th row from the first, and the last row in any case."""
    if every < 1:
        raise ValueError(f"every must be at least 1, got {every}")
    return sorted({*range(0, n_rows, every), n_rows - 1})


# ---------------------------------------------------------------- the static scene as JSON
def _region_to_json(region: Region) -> dict:
    entry = {"kind": _region_kind(region), "name": region.name, "center": list(region.center)}
    if isinstance(region, Box):
        return {**entry, "size": list(region.size)}
    return {**entry, "radius": region.radius}


def _region_from_json(entry: dict) -> Region:
    center = (float(entry["center"][0]), float(entry["center"][1]))
    if entry["kind"] == "box":
        return Box(str(entry["name"]), center, (float(entry["size"][0]), float(entry["size"][1])))
    return _ROUND_REGION_TYPES[entry["kind"]](str(entry["name"]), center, float(entry["radius"]))


def _scene_json(log: RunLog) -> str:
    return json.dumps({
        "env": log.env, "dt": log.dt, "agent_radius": log.agent_radius,
        "area_size": log.area_size, "state_names": list(log.state_names),
        "metric_names": list(log.metrics), "waypoints": log.waypoints.tolist(),
        "agent_specs": None if log.agent_specs is None else list(log.agent_specs),
        "regions": [_region_to_json(region) for region in log.regions],
        "obstacles": {"centers": log.obstacles.centers.tolist(),
                      "half_sizes": log.obstacles.half_sizes.tolist(),
                      "angles": log.obstacles.angles.tolist()},
    }, allow_nan=False)


# ---------------------------------------------------------------- writing
def write_run_mcap(path: str | Path, log: RunLog, every: int = 1) -> None:
    """Write `log` to `path`, publishing every `every`-th row (and the last); atomic."""
    rows = published_rows(len(log.states), every)
    colors = agent_colors(log.n_agents, log.agent_specs)
    trail_points = [_flat_points(agent_path) for agent_path in log.positions.transpose(1, 0, 2)]
    stride = trail_stride(len(log.states))
    with atomic_output(path, "wb") as handle:
        writer = Writer(handle)
        writer.start(profile="", library=f"mastl {__version__}")

        def channel(topic: str, schema: dict) -> int:
            schema_id = writer.register_schema(schema["title"], "jsonschema",
                                               json.dumps(schema).encode())
            return writer.register_channel(topic, "json", schema_id)

        scene_topics = (AGENTS_TOPIC, TRAILS_TOPIC, REGIONS_TOPIC, OBSTACLES_TOPIC,
                        WAYPOINTS_TOPIC)
        channels = {topic: channel(topic, SCENE_UPDATE_SCHEMA) for topic in scene_topics}
        channels[METRICS_TOPIC] = channel(METRICS_TOPIC, metrics_schema(log.metrics))
        channels[STATES_TOPIC] = channel(STATES_TOPIC, STATES_SCHEMA)
        sequence = 0

        def publish(topic: str, nanoseconds: int, message: dict) -> None:
            nonlocal sequence
            writer.add_message(channels[topic], log_time=nanoseconds, publish_time=nanoseconds,
                               sequence=sequence,
                               data=json.dumps(message, separators=(",", ":"),
                                               allow_nan=False).encode())
            sequence += 1

        publish(REGIONS_TOPIC, 0, _scene_update(_region_entity(r) for r in log.regions))
        publish(OBSTACLES_TOPIC, 0, _scene_update([_obstacles_entity(log.obstacles)]))
        publish(WAYPOINTS_TOPIC, 0, _scene_update(_waypoint_entities(log.waypoints, colors)))
        for row in rows:
            step = int(log.steps[row])
            nanoseconds = _nanoseconds(step, log.dt)
            stamp = _time(nanoseconds)
            publish(AGENTS_TOPIC, nanoseconds, _agents_update(log, row, nanoseconds, colors))
            publish(TRAILS_TOPIC, nanoseconds,
                    _trails_update(trail_points, row, stride, nanoseconds, colors))
            publish(METRICS_TOPIC, nanoseconds, {
                "timestamp": stamp, "step": step,
                **{name: _finite_or_none(series[row]) for name, series in log.metrics.items()}})
            publish(STATES_TOPIC, nanoseconds, {
                "timestamp": stamp, "step": step, "states": log.states[row].tolist(),
                "waypoint_index": log.waypoint_index[row].tolist()})
        writer.add_metadata(RUN_METADATA_NAME, log.metadata)
        writer.add_metadata(SCENE_METADATA_NAME, {"format": FORMAT_VERSION,
                                                  "scene": _scene_json(log)})
        writer.finish()


# ---------------------------------------------------------------- reading
def read_run_mcap(path: str | Path) -> RunLog:
    """The run in an MCAP file that write_run_mcap wrote, at the rows it published."""
    path = Path(path)
    with io.BytesIO(read_user_file(path, "run log", binary=True)) as handle:
        if handle.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
            raise InputFileError(f"{path} is not an MCAP file")
        handle.seek(0)
        try:
            records, messages = _read_records(handle)
        except (McapError, OSError, struct.error, ValueError) as error:
            raise InputFileError(f"{path} is a damaged or truncated MCAP file "
                                 f"({error or type(error).__name__})") from None
    if SCENE_METADATA_NAME not in records:
        raise InputFileError(f"{path} is an MCAP file but not a mastl run log: it has no "
                             f"{SCENE_METADATA_NAME} metadata")
    scene_record = records[SCENE_METADATA_NAME]
    if scene_record.get("format") != FORMAT_VERSION:
        raise InputFileError(f"{path} is a mastl run log of format "
                             f"{scene_record.get('format')!r}; this mastl reads format "
                             f"{FORMAT_VERSION}")
    try:
        return _run_log(json.loads(scene_record["scene"]), records.get(RUN_METADATA_NAME, {}),
                        messages)
    except (KeyError, IndexError, TypeError, ValueError) as error:
        raise InputFileError(f"{path} is a damaged mastl run log ({error!r})") from None


def _read_records(handle) -> tuple[dict[str, dict[str, str]], list[tuple[str, bytes]]]:
    """The metadata records by name, and the raw /mastl/states and /metrics messages."""
    reader = make_reader(handle)
    records = {record.name: record.metadata for record in reader.iter_metadata()}
    messages = [(channel.topic, message.data) for _, channel, message
                in reader.iter_messages(topics=[STATES_TOPIC, METRICS_TOPIC])]
    return records, messages


def _run_log(scene: dict, metadata: dict, messages: list[tuple[str, bytes]]) -> RunLog:
    by_step: dict[str, dict[int, dict]] = {STATES_TOPIC: {}, METRICS_TOPIC: {}}
    for topic, data in messages:
        message = json.loads(data)
        by_step[topic][int(message["step"])] = message
    steps = sorted(by_step[STATES_TOPIC])
    if sorted(by_step[METRICS_TOPIC]) != steps:
        raise ValueError("the /metrics and /mastl/states steps differ")
    states = [by_step[STATES_TOPIC][step] for step in steps]
    metrics = [by_step[METRICS_TOPIC][step] for step in steps]
    obstacles = scene["obstacles"]
    return RunLog(
        env=str(scene["env"]), dt=scene["dt"], agent_radius=scene["agent_radius"],
        area_size=scene["area_size"], state_names=tuple(scene["state_names"]),
        states=np.array([message["states"] for message in states], dtype=np.float64),
        waypoint_index=np.array([message["waypoint_index"] for message in states],
                                dtype=np.int64),
        waypoints=np.array(scene["waypoints"], dtype=np.float64),
        regions=tuple(_region_from_json(entry) for entry in scene["regions"]),
        obstacles=Obstacles.of(obstacles["centers"], obstacles["half_sizes"],
                               obstacles["angles"]),
        metrics={name: np.array([message[name] for message in metrics], dtype=np.float64)
                 for name in scene["metric_names"]},
        metadata=dict(metadata), steps=np.array(steps, dtype=np.int64),
        agent_specs=None if scene.get("agent_specs") is None else tuple(
            str(name) for name in scene["agent_specs"]))
