"""The record command (the console's Record toggle) against a real backend process on loopback: a recording
started mid-run holds what crossed the protocol while it ran (latched config, description and map first, the
states, the commands with their sender and outcome) and replays on its own; every misuse is refused with one
line naming the problem and the backend drives on; a recording stops by itself at its size limit; a folder
over its budget refuses new ones; a backend without a folder refuses the command (the last two on the toggle
itself, with real files: a backend each would cost half a minute of the suite)."""

from __future__ import annotations

import json
import time

import pytest
from mcap.reader import make_reader

from backend.recording.channels import Topic
from backend.recording.reader import read_recording
from backend.service.recording_toggle import RecordFolder, RecordToggle, SwitchTap
from backend.wire.protocol import ProtocolError
from tests.procs import backend, client, free_port, wait_online

MIB = 1024 * 1024


def _events(robot, since: int, kind: str) -> list:
    return [e for e in robot.events_after(since) if e.kind == kind]


def _refusal(robot, replies: int, timeout_s: float = 10.0) -> str:
    """The reason of the next refused reply to this client."""
    refused = lambda c: [r for r in c.replies_after(replies) if not r.accepted]  # noqa: E731
    assert robot.wait_for(refused, timeout_s), robot.events()[-3:]
    reply = refused(robot)[0]
    assert reply.command == "record"
    assert len(reply.reason.splitlines()) == 1 and len(reply.reason) < 200, reply.reason
    return reply.reason


def _record(robot, action: str, wait_for: str, timeout_s: float = 20.0):
    since = robot.events_received
    robot.send("record", action=action)
    done = lambda c: [e for e in _events(c, since, "record") if wait_for in e.message]  # noqa: E731
    assert robot.wait_for(done, timeout_s), robot.events_after(since)
    return done(robot)[0]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("recordings")


@pytest.fixture(scope="module")
def robot(folder):
    port = free_port()
    args = ("--rate", "50", "--lease-timeout", "60", "--record-dir", str(folder), "--record-max-mb", "1")
    with backend(port, *args) as proc, client(port, operator="op-r") as r:
        wait_online(r, proc)
        r.proc = proc
        yield r


def test_service_record_toggle_records_while_driving_and_the_file_replays_on_its_own(robot, folder):
    assert robot.query("config")["record_toggle"] is True
    assert robot.state.recording is None
    started = _record(robot, "start", "recording to ")
    name = started.message.split("recording to ", 1)[1].split(" ", 1)[0]
    assert name.startswith("hexapod-") and name.endswith(".mcap") and started.operator == "op-r"
    assert robot.wait_for(lambda c: c.state.recording is not None and c.state.recording.file == name, 5.0)
    assert robot.state.recording.toggled
    for _ in range(20):  # 2 s of driving, in velocity commands at 10 Hz
        robot.drive(0.05)
        time.sleep(0.1)
    robot.drive(0.0)
    time.sleep(0.3)
    stopped = _record(robot, "stop", "stopped (stopped by op-r)")
    assert robot.wait_for(lambda c: c.state.recording is None, 5.0)
    assert "messages" in stopped.message and "MB" in stopped.message

    path = folder / name
    with path.open("rb") as stream:  # the mcap package's own reader lists the channels with their schemas
        reader = make_reader(stream)
        summary = reader.get_summary()
        commands = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=[Topic.COMMANDS.value])]
    assert summary is not None
    topics = {ch.topic for ch in summary.channels.values()}
    assert {Topic.STATE.value, Topic.COMMANDS.value, Topic.CONFIG.value, Topic.MAP.value} <= topics
    recording = read_recording(path)
    assert recording.warning is None
    first = {topic for _, topic, _ in recording.messages[:3]}
    assert {Topic.CONFIG, Topic.DESCRIPTION, Topic.MAP} <= first  # the latched ones begin the file
    assert recording.count(Topic.STATE) > 2.0 * 40  # 50 Hz over the ~2.5 s it ran (a loaded machine: 40)
    assert 2.0 < recording.duration_s < 30.0
    drives = [c for c in commands if c["command"] == "velocity"]
    assert len(drives) >= 15 and all(c["sender"] == "op-r" and c["accepted"] for c in drives)


def test_service_record_misuse_is_refused_in_one_line_and_the_backend_goes_on(robot):
    replies = robot.replies_received
    robot.send("record", action="stop")
    assert _refusal(robot, replies) == "nothing is recording"
    _record(robot, "start", "recording to ")
    replies = robot.replies_received
    robot.send("record", action="start")
    assert _refusal(robot, replies).startswith("already recording to hexapod-")
    replies = robot.replies_received
    robot.send_raw("record", b'{"v": 2, "action": "rewind"}')
    assert "action" in _refusal(robot, replies)
    replies = robot.replies_received
    robot.send_raw("record", b'{"v": 2, "action": "start", "path": "/etc/passwd"}')  # no command names a path
    assert "path" in _refusal(robot, replies)
    n = robot.states_received
    assert robot.wait_for(lambda c: c.states_received > n + 20, 5.0)  # the loop went on throughout
    _record(robot, "stop", "stopped (stopped by op-r)")  # its file finished


def test_service_record_stops_by_itself_at_its_size_limit(robot, folder):
    """--record-max-mb 1: a recording of ~1 MB of states and their transforms stops with an event."""
    since = robot.events_received
    _record(robot, "start", "recording to ")
    # "stopping (it reached the 1 MB limit)", then "stopped (...): N messages, M MB" once the file is finished
    done = lambda c: [e for e in _events(c, since, "record") if "stopped (it reached the 1 MB limit)" in e.message]  # noqa: E731
    assert robot.wait_for(done, 90.0), robot.events_after(since)[-3:]
    assert robot.wait_for(lambda c: c.state.recording is None, 5.0)
    newest = max(folder.glob("*.mcap"), key=lambda p: p.stat().st_mtime)
    assert MIB <= newest.stat().st_size < 2 * MIB
    assert read_recording(newest).count(Topic.STATE) > 0


def _toggle(folder: RecordFolder | None):
    """A RecordToggle on a real SwitchTap, its outcomes collected (what the backend turns into events)."""
    outcomes: list[tuple[str, str, str, bool]] = []
    toggle = RecordToggle(SwitchTap(), folder, "hexapod", lambda *outcome: outcomes.append(outcome))
    return toggle, outcomes


def test_record_toggle_refuses_a_start_when_the_folder_is_over_its_budget(tmp_path):
    (tmp_path / "old.mcap").write_bytes(bytes(2 * MIB))
    toggle, outcomes = _toggle(RecordFolder(tmp_path, budget_bytes=MIB))
    assert toggle.start("op-b") == "recording requested by op-b"  # the folder is looked at off the loop
    toggle.close()
    reason = "the recording folder holds 2 MB of recordings, over its 1 MB budget: move some away first"
    assert outcomes == [("refused", reason, "op-b", False)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.mcap"] and toggle.status() is None


def test_record_toggle_without_a_folder_refuses_and_a_folder_it_cannot_write_is_one_line(tmp_path):
    toggle, outcomes = _toggle(None)
    with pytest.raises(ProtocolError, match=r"^recording is off in this backend: start it with --record-dir FOLDER$"):
        toggle.start("op-n")
    (tmp_path / "file").write_text("not a folder")
    toggle, outcomes = _toggle(RecordFolder(tmp_path / "file" / "sub"))
    toggle.start("op-n")
    toggle.close()
    ((kind, message, _, ok),) = outcomes
    assert kind == "refused" and not ok and "Not a directory" in message and str(tmp_path / "file") in message
    assert len(message.splitlines()) == 1


def test_record_toggle_a_start_opens_its_file_with_the_latched_messages_first(tmp_path):
    toggle, outcomes = _toggle(RecordFolder(tmp_path))
    toggle.tap.put(Topic.CONFIG, b'{"v": 2}')
    toggle.tap.put(Topic.DESCRIPTION, b'{"v": 2, "links": []}')
    toggle.start("op-s")
    for _ in range(200):
        if toggle.status() is not None:
            break
        time.sleep(0.01)
    assert toggle.status()["toggled"] and outcomes[0][0] == "record"
    assert toggle.stop("op-s").startswith("recording to hexapod-")
    assert toggle.start("op-s") == "recording requested by op-s"  # while the first file is being finished
    toggle.close()
    files = sorted(tmp_path.glob("*.mcap"))  # a second start within the same second gets <stem>-2.mcap
    assert len(files) == 2
    for path in files:
        with path.open("rb") as stream:
            topics = [ch.topic for _, ch, _ in make_reader(stream).iter_messages()]
        assert topics[:2] == [Topic.CONFIG.value, Topic.DESCRIPTION.value]
    with pytest.raises(ValueError, match="at least 1 MB"):
        RecordFolder(tmp_path, max_bytes=10)
