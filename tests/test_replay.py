"""Record a live backend and replay it over Zenoh (real processes, real Zenoh on loopback): the replay serves
the recorded states unchanged at their recorded spacing, refuses every command with a reason naming the
replay, and replays a recording cut by ``kill -9`` with a one-line warning."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zenoh

from backend.recording.channels import Topic
from backend.recording.reader import read_recording
from backend.wire.client import QueryError, RobotClient
from backend.wire.link import LinkOptions
from tests.procs import Proc, backend, free_port, running, wait_online, wait_until
from tests.recorded import record_walk

DRIVE_S = 10.0
SPACING_TOLERANCE_S = 0.005  # the bound on the replayed spacing


def _client(port: int, arrivals: list) -> RobotClient:
    link = LinkOptions(connect=(f"tcp/127.0.0.1:{port}",))
    return RobotClient(link, "hexapod", operator="ana", on_state=lambda s: arrivals.append((time.monotonic(), s)))


def _drive(robot: RobotClient, seconds: float) -> None:
    """Forward, then a turn, at 10 Hz (the deadman wants 10 Hz or more), for ``seconds`` of the backend's
    simulated time (a starved backend runs behind the wall clock), at most 6x that in wall time."""
    t0, wall_end = robot.state["t_s"], time.monotonic() + 6.0 * seconds
    while (elapsed := robot.state["t_s"] - t0) < seconds and time.monotonic() < wall_end:
        robot.drive(0.12 if elapsed < seconds / 2 else 0.06, 0.0, 0.0 if elapsed < seconds / 2 else 0.2)
        time.sleep(0.1)


def test_replay_of_a_driven_backend_serves_identical_states_at_their_spacing_and_refuses_commands(tmp_path):
    path = tmp_path / "drive.mcap"
    port, replay_port = free_port(), free_port()
    live: list = []
    with backend(port, "--record", str(path)) as proc, _client(port, live) as robot:
        wait_online(robot, proc)
        robot.send("gait", gait="tripod")
        _drive(robot, DRIVE_S)
        robot.drive(0.0)
        time.sleep(0.3)
    log = proc.log_path.read_text()
    assert proc.proc.returncode == 0, log
    assert " (0 dropped)" in log
    recording = read_recording(path)
    assert recording.warning is None
    recorded = [(ns, json.loads(data)) for ns, topic, data in recording.messages if topic is Topic.STATE]
    assert recorded[-1][1]["body"]["pos_m"][0] > 0.2  # it walked
    commands = [json.loads(m) for _, t, m in _raw(path, "/commands")]
    assert sum(c["command"] == "velocity" and c["accepted"] for c in commands) >= 50
    assert all(c["sender"] == "ana" for c in commands)

    replayed: list = []
    args = ["replay", str(path), "--listen", f"tcp/127.0.0.1:{replay_port}", "--exit-at-end", "--paused"]
    with running(args) as replay, _client(replay_port, replayed) as viewer:
        assert viewer.wait_for(lambda c: c.online, 30.0), replay.log()
        config = viewer.query("config")
        assert config["replay"]["file"] == "drive.mcap" and config["commands"] == []
        assert viewer.query("description")["replay"]["read_only"] is True
        with zenoh.open(_peer(replay_port)) as session:
            session.put("hexapod/hexapod/replay/control", json.dumps({"action": "play"}))
            assert wait_until(lambda: len(replayed) > 20, 15.0) is not None, replay.log()
            before = viewer.replies_received, viewer.events_received
            viewer.drive(0.5)
            viewer.send("gait", gait="quadruped")
            viewer.send("estop")
            try:
                viewer.upload_terrain(b"1 2 3\n", "x.xyz")
                uploaded = None
            except QueryError as err:
                uploaded = str(err)
            assert wait_until(lambda: viewer.replies_received >= before[0] + 3, 5.0) is not None
            assert replay.proc.wait(DRIVE_S + 30.0) == 0, replay.log()
    replies = viewer.replies_after(before[0])
    assert sorted(r.command for r in replies) == ["estop", "gait", "velocity"]  # an e-stop overtakes the others
    assert all(not r.accepted and "replay of drive.mcap" in r.reason and "read-only" in r.reason for r in replies)
    assert uploaded is not None and "replay of drive.mcap" in uploaded
    refusals = [e for e in viewer.events_after(before[1]) if e.kind == "refused"]
    assert {e.command for e in refusals} == {"velocity", "gait", "estop", "terrain"}

    # content: every replayed state is the recorded one, field for field; no command changed anything
    by_seq = {s["seq"]: s for _, s in recorded}
    paused_seq = replayed[0][1].seq  # put again while paused, before the play
    replayed_states = [(t, s) for t, s in replayed if s.seq != paused_seq]
    assert len(replayed_states) >= len(recorded) - 2  # the first one or two went out before play
    for _, state in replayed_states:
        assert json.loads(json.dumps(_plain(state))) == by_seq[state.seq]
    live_by_seq = {s.seq: s for _, s in live}
    # every state the live client also saw is the replayed one exactly; how many it saw is the live client's
    # own business (a loaded machine makes it miss some: 544 of 734 in one CI run, 95 % or more when quieter)
    both = [s for _, s in replayed_states if s.seq in live_by_seq]
    assert len(both) >= 0.5 * len(recorded)
    assert all(live_by_seq[s.seq] == s for s in both)
    # timing: each replayed interval against the recorded one
    recorded_t = {s["seq"]: ns / 1e9 for ns, s in recorded}
    seqs = [s.seq for _, s in replayed_states]
    arrivals = np.array([t for t, _ in replayed_states])
    original = np.array([recorded_t[q] for q in seqs])
    error = np.abs(np.diff(arrivals) - np.diff(original))
    drift = np.abs(arrivals - original - np.median(arrivals - original))
    print(f"replayed {len(seqs)} states: spacing error median {np.median(error) * 1e3:.2f} ms, "
          f"p95 {np.percentile(error, 95) * 1e3:.2f} ms, max {error.max() * 1e3:.2f} ms; "
          f"drift p95 {np.percentile(drift, 95) * 1e3:.2f} ms, max {drift.max() * 1e3:.2f} ms")  # fmt: skip
    # the arrivals are this test's own, on a 2-core machine shared with the suite's other worker: p95 2.9-4.5 ms
    # beside light tests; 9 ms, median 0.9 ms, one stall of 465 ms, beside a browser test; median 2.4 ms, p75 5.1 ms
    # on a clean clone at load average 8-20: the tail is the machine, the median is the replay's pacing
    assert np.median(error) < SPACING_TOLERANCE_S
    offset = arrivals - original  # no drift: each state arrives at its recorded time plus one constant
    assert np.percentile(np.abs(offset - np.median(offset)), 75) < SPACING_TOLERANCE_S


def test_replay_of_a_recording_cut_by_kill_9_warns_in_one_line_and_replays_it(tmp_path):
    path = tmp_path / "killed.mcap"
    port = free_port()
    live: list = []
    with backend(port, "--record", str(path)) as proc, _client(port, live) as robot:
        wait_online(robot, proc)
        _drive(robot, 3.0)  # the writer finishes a chunk every second
        proc.kill()
    recording = read_recording(path)
    assert recording.warning is not None and "cut short" in recording.warning
    assert recording.count(Topic.STATE) >= 50
    replay = Proc(["replay", str(path), "--listen", f"tcp/127.0.0.1:{free_port()}", "--exit-at-end", "--speed", "8"])
    assert replay.proc.wait(60.0) == 0, replay.log()
    log = replay.log()
    replay.stop()
    warnings = [line for line in log.splitlines() if "warning" in line]
    assert len(warnings) == 1 and warnings[0].startswith(f"hexapod: warning: {path} is cut short")
    assert warnings[0].endswith(f"replaying its complete chunks ({recording.duration_s:.1f} s)")
    assert f"replayed {recording.count(Topic.STATE)} states" in log


def _peer(port: int) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return conf


def _raw(path, topic: str):
    from mcap.reader import make_reader

    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=[topic]):
            yield message.log_time, channel.topic, message.data


def _plain(state) -> dict:
    import msgspec

    return msgspec.to_builtins(state)


def test_replay_from_a_position_at_a_speed_as_another_robot(tmp_path):
    path = tmp_path / "walk.mcap"
    record_walk(path, 4.0)
    port = free_port()
    arrivals: list = []
    args = ["replay", str(path), "--listen", f"tcp/127.0.0.1:{port}", "--from", "2.5", "--speed", "2",
            "--robot-id", "rescue-2", "--paused", "--exit-at-end"]  # fmt: skip
    link = LinkOptions(connect=(f"tcp/127.0.0.1:{port}",))
    on_state = lambda s: arrivals.append((time.monotonic(), s))  # noqa: E731
    with running(args) as replay, RobotClient(link, "rescue-2", operator="ana", on_state=on_state) as viewer:
        assert viewer.wait_for(lambda c: c.online and c.state is not None, 30.0), replay.log()
        assert viewer.query("config")["robot_id"] == "rescue-2"
        held = viewer.state["t_s"]
        viewer.replay_control("play")
        assert replay.proc.wait(30.0) == 0, replay.log()
    recorded = [json.loads(d)["t_s"] for _, t, d in read_recording(path).messages if t is Topic.STATE]
    assert held == pytest.approx(recorded[0] + 2.5, abs=0.03)  # paused at 2.5 s into the recording
    played = [(t, s.t_s) for t, s in arrivals if s.t_s > held]
    assert played[-1][1] == recorded[-1]
    wall = played[-1][0] - played[0][0]
    assert wall == pytest.approx((played[-1][1] - played[0][1]) / 2.0, abs=0.1)  # at twice the speed


def test_replay_cli_records_a_scenario_and_refuses_bad_record_paths(tmp_path):
    import subprocess
    import sys

    def hexapod(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "backend.cli", *args], capture_output=True, text=True,
                              timeout=120, stdin=subprocess.DEVNULL)  # fmt: skip

    out = tmp_path / "walk.mcap"
    result = hexapod("scenario", "walk", "--duration", "1", "--out", str(tmp_path / "w"), "--record", str(out))
    assert result.returncode == 0, result.stderr
    assert f"to {out} (0 dropped)" in result.stdout
    assert read_recording(out).count(Topic.STATE) == 51  # 50 Hz of simulated time, both ends
    result = hexapod("backend", "--record", str(tmp_path / "x.txt"), "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert result.returncode == 1 and result.stderr.strip() == (
        f"hexapod: error: --record {tmp_path / 'x.txt'}: the file name must end in .mcap"
    )
    result = hexapod("backend", "--record", "/proc/no/x.mcap", "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert result.returncode == 1 and len(result.stderr.strip().splitlines()) == 1 and "/proc/no" in result.stderr
