"""Run logs as MCAP: read back with the mcap package itself, checked against Foxglove's schemas."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from mastl_cli.dsl.spec import Ball, Box, Diamond
from mastl_cli.errors import InputFileError
from mastl_cli.io import mcap_log
from mastl_cli.io.mcap_log import MAX_TRAIL_POINTS, read_run_mcap, write_run_mcap
from mastl_cli.io.scene import Obstacles, RunLog

FOXGLOVE_SCHEMAS = Path(__file__).resolve().parents[1].parent / "shared" / "foxglove-schemas"
SCENE_TOPICS = ("/agents", "/trails", "/regions", "/obstacles", "/waypoints")
STATIC_TOPICS = ("/regions", "/obstacles", "/waypoints")
FRAME_TOPICS = ("/agents", "/trails", "/metrics", "/mastl/states")


def make_log(n_rows: int = 50, n_agents: int = 3, seed: int = 0, **changes) -> RunLog:
    """A dubins run: agents drift along random headings and finish one after another."""
    rng = np.random.default_rng(seed)
    steps = np.arange(n_rows)
    starts = rng.uniform(0.5, 3.5, size=(n_agents, 2))
    headings = rng.uniform(-np.pi, np.pi, size=n_agents)
    speed = 0.5
    direction = np.stack([np.cos(headings), np.sin(headings)], axis=-1)
    positions = starts[None] + 0.03 * speed * steps[:, None, None] * direction[None]
    states = np.concatenate([positions, np.broadcast_to(headings, (n_rows, n_agents))[..., None],
                             np.full((n_rows, n_agents, 1), speed)], axis=-1)
    n_waypoints = 4
    finish_rows = np.linspace(n_rows // 2, n_rows - 1, n_agents).astype(int)
    waypoint_index = np.minimum(steps[:, None] * n_waypoints // finish_rows[None] + 1,
                                n_waypoints)
    fields = dict(
        env="dubins", dt=0.03, agent_radius=0.05, area_size=4.0,
        state_names=("x", "y", "theta", "v"), states=states, waypoint_index=waypoint_index,
        waypoints=rng.uniform(0.0, 4.0, size=(n_agents, n_waypoints, 2)),
        regions=(Box("home", (0.5, 0.5), (0.6, 0.4)), Ball("pond", (2.0, 2.0), 0.4),
                 Diamond("gem", (3.0, 1.0), 0.3), Box("dock", (3.5, 3.5), (0.5, 0.5))),
        obstacles=Obstacles.of([[1.0, 2.5], [2.5, 1.0]], [[0.2, 0.1], [0.3, 0.15]], [0.3, 1.2]),
        metrics={"min_agent_distance": rng.uniform(0.1, 1.0, n_rows),
                 "finished_fraction": (waypoint_index >= n_waypoints).mean(axis=1),
                 "unsafe_agents": np.zeros(n_rows)},
        metadata={"spec_sha256": "ab" * 32, "env": "dubins", "seed": str(seed), "planner": "gnn"},
    )
    return RunLog(**{**fields, **changes})


def expected_rows(n_rows: int, every: int) -> list[int]:
    return sorted({*range(0, n_rows, every), n_rows - 1})


@pytest.fixture(scope="module")
def log() -> RunLog:
    return make_log()


@pytest.fixture(scope="module")
def written(log, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    write_run_mcap(path, log, every=7)
    return path


def read_all(path: Path):
    """(schema, channel, decoded JSON, message) of every message, and the file's summary."""
    with path.open("rb") as handle:
        reader = make_reader(handle)
        messages = [(schema, channel, json.loads(message.data), message)
                    for schema, channel, message in reader.iter_messages()]
        return messages, reader.get_summary(), list(reader.iter_metadata())


def on_topic(messages, topic):
    return [entry for entry in messages if entry[1].topic == topic]


def validator(schema: dict):
    cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
    cls.check_schema(schema)
    return cls(schema)


def test_schemas_and_channels(written):
    _, summary, _ = read_all(written)
    schemas = {schema.id: schema for schema in summary.schemas.values()}
    by_topic = {channel.topic: (channel, schemas[channel.schema_id])
                for channel in summary.channels.values()}
    assert set(by_topic) == {*SCENE_TOPICS, "/metrics", "/mastl/states"}
    for topic, (channel, schema) in by_topic.items():
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema"
        expected = {"/metrics": "mastl.Metrics", "/mastl/states": "mastl.AgentStates"}
        assert schema.name == expected.get(topic, "foxglove.SceneUpdate")
        assert json.loads(schema.data)["title"] == schema.name
        validator(json.loads(schema.data))  # a well-formed schema


@pytest.mark.parametrize("every", [1, 7, 10, 49, 50, 200])
def test_message_counts_follow_every(log, tmp_path, every):
    path = tmp_path / "run.mcap"
    write_run_mcap(path, log, every=every)
    messages, summary, _ = read_all(path)
    n_frames = math.ceil(len(log.states) / every) + (1 if (len(log.states) - 1) % every else 0)
    assert n_frames == len(expected_rows(len(log.states), every))
    counts = {channel.topic: summary.statistics.channel_message_counts[channel.id]
              for channel in summary.channels.values()}
    assert counts == {**{topic: n_frames for topic in FRAME_TOPICS},
                      **{topic: 1 for topic in STATIC_TOPICS}}
    steps = [decoded["step"] for _, _, decoded, _ in on_topic(messages, "/mastl/states")]
    assert steps == expected_rows(len(log.states), every)


def test_every_must_be_positive(log, tmp_path):
    with pytest.raises(ValueError):
        write_run_mcap(tmp_path / "run.mcap", log, every=0)


def test_scene_messages_validate_against_official_foxglove_schemas(written):
    messages, _, _ = read_all(written)
    official = {}
    for schema, _, decoded, _ in messages:
        if schema.name.startswith("foxglove."):
            if schema.name not in official:
                file = FOXGLOVE_SCHEMAS / f"{schema.name.removeprefix('foxglove.')}.json"
                official[schema.name] = validator(json.loads(file.read_text()))
            official[schema.name].validate(decoded)
    assert set(official) == {"foxglove.SceneUpdate"}


def test_every_message_validates_against_its_own_schema(written):
    messages, _, _ = read_all(written)
    own = {}
    for schema, _, decoded, _ in messages:
        own.setdefault(schema.id, validator(json.loads(schema.data))).validate(decoded)


def test_scene_content(log, written):
    messages, _, _ = read_all(written)
    (regions,) = [decoded for _, _, decoded, _ in on_topic(messages, "/regions")]
    shapes = {entity["id"]: entity for entity in regions["entities"]}
    assert set(shapes) == {f"region/{region.name}" for region in log.regions}
    assert len(shapes["region/home"]["cubes"]) == 1 and not shapes["region/home"]["cylinders"]
    assert shapes["region/pond"]["cylinders"][0]["size"]["x"] == pytest.approx(0.8)
    diamond = shapes["region/gem"]["cubes"][0]
    assert diamond["pose"]["orientation"]["z"] == pytest.approx(math.sin(math.pi / 8))
    assert diamond["size"]["x"] == pytest.approx(0.3 * math.sqrt(2), abs=1e-4)
    assert [text["text"] for entity in regions["entities"] for text in entity["texts"]] == \
        [region.name for region in log.regions]
    (obstacles,) = [decoded for _, _, decoded, _ in on_topic(messages, "/obstacles")]
    cubes = obstacles["entities"][0]["cubes"]
    assert [cube["pose"]["orientation"]["z"] for cube in cubes] == \
        pytest.approx(np.sin(log.obstacles.angles / 2))
    assert [cube["size"]["y"] for cube in cubes] == pytest.approx([0.2, 0.3])
    (waypoints,) = [decoded for _, _, decoded, _ in on_topic(messages, "/waypoints")]
    assert len(waypoints["entities"]) == log.n_agents
    assert all(len(entity["spheres"]) == log.waypoints.shape[1] for entity in
               waypoints["entities"])
    for _, _, decoded, message in on_topic(messages, "/regions") + \
            on_topic(messages, "/obstacles") + on_topic(messages, "/waypoints"):
        assert message.log_time == 0
        assert all(entity["lifetime"] == {"sec": 0, "nsec": 0} and entity["frame_locked"]
                   and entity["frame_id"] == "world" for entity in decoded["entities"])


def test_agents_show_heading_and_grey_out_when_finished(log, written):
    messages, _, _ = read_all(written)
    last = on_topic(messages, "/agents")[-1][2]["entities"][0]
    assert len(last["spheres"]) == len(last["arrows"]) == log.n_agents
    assert last["spheres"][0]["size"]["x"] == pytest.approx(2 * log.agent_radius)
    assert last["arrows"][1]["pose"]["orientation"]["z"] == \
        pytest.approx(math.sin(log.states[-1, 1, 2] / 2))
    assert log.finished[-1].all()
    assert {(sphere["color"]["r"], sphere["color"]["g"]) for sphere in last["spheres"]} == \
        {(0.6, 0.6)}
    first = on_topic(messages, "/agents")[0][2]["entities"][0]
    assert len({sphere["color"]["r"] for sphere in first["spheres"]}) == log.n_agents


def test_single_integrator_agents_have_no_arrows(tmp_path):
    log = make_log()
    si_log = make_log(env="si", state_names=("x", "y"), states=log.states[:, :, :2])
    write_run_mcap(tmp_path / "si.mcap", si_log)
    messages, _, _ = read_all(tmp_path / "si.mcap")
    assert all(not decoded["entities"][0]["arrows"]
               for _, _, decoded, _ in on_topic(messages, "/agents"))


def test_trails_follow_the_path_and_stay_small(tmp_path):
    log = make_log(n_rows=1000, n_agents=2)
    write_run_mcap(tmp_path / "long.mcap", log, every=37)
    messages, _, _ = read_all(tmp_path / "long.mcap")
    frames = on_topic(messages, "/trails")
    for (_, _, trail, _), (_, _, states, _) in zip(frames, on_topic(messages, "/mastl/states")):
        for line, position in zip(trail["entities"][0]["lines"], states["states"]):
            assert 1 <= len(line["points"]) <= MAX_TRAIL_POINTS
            end = line["points"][-1]
            assert (end["x"], end["y"]) == pytest.approx(position[:2], abs=1e-4)
    first_points = frames[-1][2]["entities"][0]["lines"][0]["points"][0]
    assert (first_points["x"], first_points["y"]) == pytest.approx(log.positions[0, 0],
                                                                   abs=1e-4)


def test_timestamps_are_sim_time(log, written):
    messages, _, _ = read_all(written)
    for topic in FRAME_TOPICS:
        frames = on_topic(messages, topic)
        times = [message.log_time for *_, message in frames]
        assert times == sorted(set(times))
        for (_, _, decoded, message), step in zip(frames, expected_rows(len(log.states), 7)):
            assert message.log_time == message.publish_time == round(step * log.dt * 1e9)
            stamps = [entity["timestamp"] for entity in decoded["entities"]] \
                if "entities" in decoded else [decoded["timestamp"]]
            for stamp in stamps:
                assert stamp["sec"] * 10**9 + stamp["nsec"] == message.log_time


def test_metadata_records(log, written):
    _, _, records = read_all(written)
    by_name = {record.name: record.metadata for record in records}
    assert by_name["mastl"] == log.metadata
    scene = json.loads(by_name["mastl.scene"]["scene"])
    assert (scene["env"], scene["dt"], scene["agent_radius"], scene["area_size"]) == \
        ("dubins", 0.03, 0.05, 4.0)
    assert scene["state_names"] == ["x", "y", "theta", "v"]
    assert np.array_equal(scene["waypoints"], log.waypoints)
    assert [region["kind"] for region in scene["regions"]] == ["box", "ball", "diamond", "box"]
    assert np.array_equal(scene["obstacles"]["angles"], log.obstacles.angles)


def test_metrics_topic_is_flat_numbers(log, written):
    messages, _, _ = read_all(written)
    rows = expected_rows(len(log.states), 7)
    for (_, _, decoded, _), row in zip(on_topic(messages, "/metrics"), rows):
        assert set(decoded) == {"timestamp", "step", *log.metrics}
        for name, series in log.metrics.items():
            assert decoded[name] == series[row]


@pytest.mark.parametrize("every", [1, 7])
def test_round_trip_at_published_rows(log, tmp_path, every):
    path = tmp_path / "run.mcap"
    write_run_mcap(path, log, every=every)
    back = read_run_mcap(path)
    rows = expected_rows(len(log.states), every)
    assert np.array_equal(back.steps, rows)
    assert np.array_equal(back.states, log.states[rows])
    assert np.array_equal(back.waypoint_index, log.waypoint_index[rows])
    assert back.metrics.keys() == log.metrics.keys()
    for name, series in log.metrics.items():
        assert np.array_equal(back.metrics[name], series[rows])
    assert (back.env, back.dt, back.agent_radius, back.area_size, back.state_names) == \
        (log.env, log.dt, log.agent_radius, log.area_size, log.state_names)
    assert np.array_equal(back.waypoints, log.waypoints)
    assert back.regions == log.regions
    for ours, theirs in zip(back.obstacles, log.obstacles):
        assert np.array_equal(ours, theirs)
    assert back.metadata == log.metadata


def test_a_read_log_writes_the_same_steps_again(written, tmp_path):
    once = read_run_mcap(written)
    write_run_mcap(tmp_path / "again.mcap", once)
    twice = read_run_mcap(tmp_path / "again.mcap")
    assert np.array_equal(twice.steps, once.steps)
    assert np.array_equal(twice.states, once.states)


def test_no_obstacles_and_non_finite_metrics(tmp_path):
    series = np.ones(50)
    series[3], series[4] = np.inf, np.nan
    log = make_log(obstacles=Obstacles.none(), metrics={"min_agent_distance": series})
    write_run_mcap(tmp_path / "run.mcap", log)
    messages, _, _ = read_all(tmp_path / "run.mcap")
    assert on_topic(messages, "/metrics")[3][2]["min_agent_distance"] is None
    back = read_run_mcap(tmp_path / "run.mcap")
    assert back.obstacles.centers.shape == (0, 2)
    assert np.isnan(back.metrics["min_agent_distance"][[3, 4]]).all()
    assert np.array_equal(back.metrics["min_agent_distance"][5:], series[5:])


def _foreign_mcap(path: Path) -> None:
    with path.open("wb") as handle:
        writer = Writer(handle)
        writer.start()
        schema = writer.register_schema("x", "jsonschema", b"{}")
        channel = writer.register_channel("/x", "json", schema)
        writer.add_message(channel, log_time=0, publish_time=0, data=b"{}")
        writer.finish()


@pytest.mark.parametrize("content", ["empty", "text", "truncated", "foreign", "missing",
                                     "directory"])
def test_bad_files_raise_input_file_error(written, tmp_path, content):
    path = tmp_path / "bad.mcap"
    if content == "empty":
        path.write_bytes(b"")
    elif content == "text":
        path.write_text("x,y\n1,2\n")
    elif content == "truncated":
        path.write_bytes(written.read_bytes()[:300])
    elif content == "foreign":
        _foreign_mcap(path)
    elif content == "directory":
        path.mkdir()
    with pytest.raises(InputFileError) as caught:
        read_run_mcap(path)
    assert str(path) in str(caught.value) and "\n" not in str(caught.value)


def test_failed_write_leaves_no_file(log, tmp_path, monkeypatch):
    target = tmp_path / "run.mcap"
    target.write_bytes(b"old")

    def broken_finish(self):
        raise RuntimeError("disk full")

    monkeypatch.setattr(mcap_log.Writer, "finish", broken_finish)
    with pytest.raises(RuntimeError):
        write_run_mcap(target, log)
    with pytest.raises(RuntimeError):
        write_run_mcap(tmp_path / "new.mcap", log)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["run.mcap"]
    assert target.read_bytes() == b"old"


def test_missing_folder_is_an_input_file_error(log, tmp_path):
    with pytest.raises(InputFileError):
        write_run_mcap(tmp_path / "no" / "run.mcap", log)
