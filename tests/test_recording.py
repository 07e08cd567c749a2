"""Recordings (backend/recording/): the MCAP file's channels and schemas, Foxglove's messages, rotation, a file
cut short, garbage files, and a full queue that drops instead of blocking. Real MuJoCo states (a short walk
recorded as a scenario records it); the live backend and the replay over Zenoh are tests/test_replay.py."""

from __future__ import annotations

import base64
import json
import subprocess
import sys
import time
from pathlib import Path

import foxglove.messages as fox
import jsonschema
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from backend.recording.channels import Topic
from backend.recording.reader import RecordingError, read_recording
from backend.recording.writer import MIB, Recorder, RecordingLimits, rotated_path
from backend.wire import protocol
from tests.recorded import record_walk

WALK_S = 1.2  # 60 states at 50 Hz


@pytest.fixture(scope="module")
def walk_file(tmp_path_factory) -> Path:
    """A real walk, recorded by the scenario recorder (the backend's state message, 50 Hz of simulated time),
    and two commands with their outcome."""
    path = tmp_path_factory.mktemp("rec") / "walk.mcap"
    walk = tmp_path_factory.mktemp("rec") / "walk-only.mcap"
    record_walk(walk, WALK_S)
    with Recorder(path, robot_id="hexapod", source="test", block=True) as recorder:
        for _, channel, message in _messages(walk):
            if channel.topic in ("/state", "/events", "/config", "/description", "/map"):
                recorder.put(Topic(channel.topic), message.data, message.log_time)
        recorder.command("hexapod/hexapod/cmd/ana/velocity", b'{"vx_mps": 7}', False, "vx_mps: too fast", 1.0)
        recorder.command("hexapod/hexapod/cmd/ana/gait", b'{"gait": "tripod"}', True, None, 1.0)
    return path


def _messages(path: Path):
    with path.open("rb") as f:
        yield from make_reader(f).iter_messages()


def _protobuf_class(schema_data: bytes, name: str):
    """The message class of ``name`` from a FileDescriptorSet (a Foxglove channel's schema)."""
    files = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def test_recording_opens_with_mcap_and_lists_every_channel_with_its_schema(walk_file):
    with walk_file.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    counts = summary.statistics.channel_message_counts
    by_topic = {
        ch.topic: (summary.schemas[ch.schema_id], ch, counts.get(cid, 0)) for cid, ch in summary.channels.items()
    }
    assert set(by_topic) == {t.value for t in Topic}
    states = by_topic["/state"][2]
    assert states == pytest.approx(WALK_S * 50, abs=2)
    assert by_topic["/tf"][2] == by_topic["/stability"][2] == states  # one of each per state
    assert by_topic["/commands"][2] == 2 and by_topic["/description"][2] == by_topic["/robot_scene"][2] == 1
    for topic in ("/state", "/events", "/commands", "/stability", "/config", "/description", "/map"):
        schema, channel, _ = by_topic[topic]
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        assert schema.name.startswith("hexapod.")
        json.loads(schema.data)  # a JSON Schema
    for topic, kind in (("/tf", fox.FrameTransforms), ("/terrain_cloud", fox.PointCloud),
                        ("/lidar_cloud", fox.PointCloud), ("/robot_scene", fox.SceneUpdate)):  # fmt: skip
        schema, channel, _ = by_topic[topic]
        expected = kind.get_schema()  # the SDK's own schema, byte for byte
        assert (schema.name, schema.encoding, schema.data) == (expected.name, expected.encoding, bytes(expected.data))
        assert channel.message_encoding == "protobuf"


def test_recording_json_messages_validate_against_their_channel_schema(walk_file):
    seen: dict[str, int] = {}
    for schema, channel, message in _messages(walk_file):
        if schema.encoding != "jsonschema":
            continue
        jsonschema.validate(json.loads(message.data), json.loads(schema.data))
        seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert {"/state", "/stability", "/commands", "/config", "/description", "/map"} <= set(seen)
    commands = [json.loads(m.data) for _, ch, m in _messages(walk_file) if ch.topic == "/commands"]
    assert [(c["sender"], c["command"], c["accepted"], c["reason"]) for c in commands] == [
        ("ana", "velocity", False, "vx_mps: too fast"),
        ("ana", "gait", True, None),
    ]


def test_recording_foxglove_transforms_decode_with_their_schema_and_match_the_state(walk_file):
    messages = list(_messages(walk_file))
    description = next(json.loads(m.data) for _, ch, m in messages if ch.topic == "/description")
    states = [(m.log_time, json.loads(m.data)) for _, ch, m in messages if ch.topic == "/state"]
    tfs = [(m.log_time, s, m.data) for s, ch, m in messages if ch.topic == "/tf"]
    assert len(tfs) == len(states)
    frame_transforms = _protobuf_class(tfs[0][1].data, "foxglove.FrameTransforms")
    for (t_state, state), (t_tf, _, data) in zip(states, tfs, strict=True):
        decoded = frame_transforms.FromString(data)
        assert t_tf == t_state
        names = [t.child_frame_id for t in decoded.transforms]
        assert names == ["body", *(link["name"] for link in description["links"])]
        body = decoded.transforms[0]
        assert [body.translation.x, body.translation.y, body.translation.z] == state["body"]["pos_m"]
        qw, qx, qy, qz = state["links"][-1][3:]
        last = decoded.transforms[-1].rotation
        assert (last.w, last.x, last.y, last.z) == (qw, qx, qy, qz)
        assert {t.parent_frame_id for t in decoded.transforms} == {"world"}
    scene_schema, _, scene = next((s, ch, m) for s, ch, m in messages if ch.topic == "/robot_scene")
    entities = _protobuf_class(scene_schema.data, "foxglove.SceneUpdate").FromString(scene.data).entities
    assert [e.frame_id for e in entities] == [link["name"] for link in description["links"]]
    drawn = sum(len(e.cubes) + len(e.spheres) + len(e.cylinders) + len(e.triangles) for e in entities)
    assert drawn == sum(len(link["geoms"]) for link in description["links"]) > 0  # every geom drawn


def test_recording_foxglove_point_clouds_carry_the_points(tmp_path):
    points = [[0.0, 1.0, 2.0], [3.0, 4.5, -1.0]]
    lidar = {"v": 2, "t_s": 1.0, "count": 2, "sweep_progress": 0.5, "dtype": "<f4",
             "points_b64": base64.b64encode(np.array(points, "<f4").tobytes()).decode()}  # fmt: skip
    heights = np.array([[0.0, 0.5, np.nan], [1.0, 1.5, 2.0]], "<f4")  # rows along +y, columns along +x
    grid = {"v": 2, "kind": "grid", "name": "t", "origin_xy_m": [1.0, 2.0], "resolution_m": 0.5, "shape": [2, 3],
            "dtype": "<f4", "heights_b64": base64.b64encode(heights.tobytes()).decode()}  # fmt: skip
    path = tmp_path / "lidar.mcap"
    with Recorder(path, robot_id="hexapod", source="test") as recorder:
        recorder.put(Topic.LIDAR, protocol.encode(lidar))
        recorder.put(Topic.MAP, protocol.encode({"v": 2, "kind": "flat", "ground_z_m": 0.0}))  # no cloud for it
        recorder.put(Topic.MAP, protocol.encode(grid))
    clouds = {}
    for schema, channel, message in _messages(path):
        if channel.topic in ("/lidar_cloud", "/terrain_cloud"):
            cloud = _protobuf_class(schema.data, "foxglove.PointCloud").FromString(message.data)
            assert cloud.frame_id == "world" and cloud.point_stride == 12
            assert [f.name for f in cloud.fields] == ["x", "y", "z"]
            clouds[channel.topic] = np.frombuffer(cloud.data, "<f4").reshape(-1, 3).tolist()
    assert clouds["/lidar_cloud"] == points
    assert clouds["/terrain_cloud"] == [[1.0, 2.0, 0.0], [1.5, 2.0, 0.5], [1.0, 2.5, 1.0], [1.5, 2.5, 1.5],
                                        [2.0, 2.5, 2.0]]  # the unknown cell left out  # fmt: skip


def test_recording_rotates_by_duration_and_each_file_stands_alone(walk_file, tmp_path):
    states = [(m.log_time, m.data) for _, ch, m in _messages(walk_file) if ch.topic == "/state"]
    latched = {ch.topic: m.data for _, ch, m in _messages(walk_file) if ch.topic in ("/config", "/description")}
    path = tmp_path / "run.mcap"
    limits = RecordingLimits(max_s=1.0)
    t0 = states[0][0]
    with Recorder(path, robot_id="hexapod", source="test", limits=limits, block=True) as recorder:
        recorder.put(Topic.CONFIG, latched["/config"], t0)
        recorder.put(Topic.DESCRIPTION, latched["/description"], t0)
        for i in range(3):  # the walk three times over, 1.2 s each: 3.6 s in files of 1 s
            for ns, data in states:
                recorder.put(Topic.STATE, data, ns + round(i * WALK_S * 1e9))
    assert recorder.files == [rotated_path(path, i) for i in range(1, 5)]
    assert [p.name for p in recorder.files] == ["run.mcap", "run-2.mcap", "run-3.mcap", "run-4.mcap"]
    total = 0
    for file in recorder.files:
        recording = read_recording(file)
        assert recording.warning is None
        assert recording.count(Topic.CONFIG) == recording.count(Topic.DESCRIPTION) == 1  # each file has them
        total += recording.count(Topic.STATE)
    assert total == 3 * len(states)


def test_recording_cut_short_replays_its_complete_chunks_with_a_warning(walk_file, tmp_path):
    chunked = tmp_path / "chunked.mcap"  # the walk again in small chunks, as a long recording has many
    with Recorder(chunked, robot_id="hexapod", source="test", limits=RecordingLimits(chunk_bytes=20_000),
                  block=True) as recorder:  # fmt: skip
        for _, channel, message in _messages(walk_file):
            if channel.topic in ("/state", "/config", "/description"):
                recorder.put(Topic(channel.topic), message.data, message.log_time)
    data = chunked.read_bytes()
    complete = read_recording(chunked)
    assert complete.warning is None
    counts = []
    for fraction in (0.3, 0.5, 0.7):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        try:
            recording = read_recording(cut)
        except RecordingError as err:  # cut inside the first chunk: nothing complete
            assert "no complete chunk" in str(err)
            counts.append(0)
            continue
        assert recording.warning is not None and "cut short" in recording.warning and "\n" not in recording.warning
        kept = [m for m in recording.messages if m[1] is Topic.STATE]
        assert kept == [m for m in complete.messages if m[1] is Topic.STATE][: len(kept)]  # the same, in order
        counts.append(len(kept))
    assert counts == sorted(counts) and 0 < counts[0] < complete.count(Topic.STATE)


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"", "empty file"),
        (b"hello, this is not a recording\n", "not an MCAP file"),
        (b"\x89MC", "not an MCAP file"),
        (b"\x89MCAP0\r\n\x01\x20\x00", "header cut short"),
        (b"\x89MCAP0\r\n" + bytes(range(200)), "header cut short or damaged"),
    ],
)
def test_recording_garbage_files_are_refused_in_one_line(tmp_path, content, problem):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(RecordingError) as err:
        read_recording(path)
    assert problem in str(err.value) and "bad.mcap" in str(err.value) and "\n" not in str(err.value)


def test_recording_cli_replay_refuses_garbage_with_one_line_and_exit_code_1(tmp_path):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x00" * 64)
    result = subprocess.run([sys.executable, "-m", "backend.cli", "replay", str(garbage)], capture_output=True,
                            text=True, timeout=60, stdin=subprocess.DEVNULL)  # fmt: skip
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [f"hexapod: error: {garbage}: not an MCAP file (it does not start "
                                                  "with the MCAP magic bytes)"]  # fmt: skip


def test_recording_full_queue_drops_and_counts_never_blocks(tmp_path):
    limits = RecordingLimits(queue_size=16, flush_s=60.0)
    with Recorder(tmp_path / "q.mcap", robot_id="hexapod", source="test", limits=limits) as recorder:
        t0 = time.perf_counter()
        for i in range(20_000):
            recorder.command("hexapod/hexapod/cmd/ana/lease", b"{}", True, None, i * 0.002)
        offered_s = time.perf_counter() - t0
    kept = sum(1 for _, ch, _ in _messages(tmp_path / "q.mcap") if ch.topic == "/commands")
    assert recorder.dropped > 0 and kept + recorder.dropped == 20_000
    assert offered_s < 2.0  # 20,000 offers never waited for the writer (the per-call cost is in bench/recording.py)


def test_recording_limits_refuse_nonsense():
    with pytest.raises(ValueError, match="at least 1 MiB"):
        RecordingLimits(max_bytes=MIB // 2)
    with pytest.raises(ValueError, match="duration limit"):
        RecordingLimits(max_s=0.1)


def test_recording_disk_full_stops_the_recording_in_one_line_not_the_caller(capsys):
    recorder = Recorder(Path("/dev/full"), robot_id="hexapod", source="test")  # every write: ENOSPC
    for _ in range(200):
        recorder.put(Topic.EVENTS, b"{}" * 1000)  # still never blocks nor raises
    recorder.close()
    assert recorder.failed is not None and "No space left on device" in recorder.failed
    lines = [line for line in capsys.readouterr().err.splitlines() if line]
    assert lines == [f"hexapod: warning: {recorder.failed}"]
