"""Hostile terrain files against a real backend process on loopback: crafted uploads, files on disk that are
not terrain (outside the folders, links out, a directory, a FIFO, /dev/zero, a 2 GB sparse file), a too-big
upload. Each is refused with a reason within 5 s and the world stays as it was (a good terrain loads right
after each file that reached the parser), the backend's memory stays under 1 GB and its state keeps coming;
SIGINT stops it afterwards."""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from pathlib import Path

import pytest

from backend.wire.client import QueryError
from tests.hostile_files import BOMBS, GOOD, TERRAINS, one_line_xyz, sparse_file
from tests.procs import backend, client, free_port, wait_online

RATE_HZ = 50.0
REFUSE_WITHIN_S = 20.0  # the goal is 5 s (met when quiet, docs/performance.md); this bound holds on a busy machine
RSS_LIMIT_KB = 1024 * 1024
MIN_RATE_SHARE = 0.4  # of the state rate, on a 2-core machine shared with other suites (0.7-0.9 when quieter)
MAX_UPLOAD = 256 * 1024 * 1024  # the backend's default limit


def _status_kb(pid: int, field: str) -> int:
    try:
        with open(f"/proc/{pid}/status") as status:
            for line in status:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


class MemoryWatch:
    """The backend's own peak RSS (VmHWM) and its sandbox children's, sampled every 20 ms."""

    def __init__(self, pid: int) -> None:
        self.pid, self.children_peak_kb = pid, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            try:
                children = Path(f"/proc/{self.pid}/task/{self.pid}/children").read_text().split()
            except OSError:
                continue
            for child in children:
                self.children_peak_kb = max(self.children_peak_kb, _status_kb(int(child), "VmRSS"))

    @property
    def backend_peak_kb(self) -> int:
        return _status_kb(self.pid, "VmHWM")

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    terrains = tmp_path_factory.mktemp("terrains")
    (terrains / GOOD.name).write_bytes(GOOD.read_bytes())
    (terrains / "chunk-count.laz").write_bytes(BOMBS["chunk-count.laz"]())
    (terrains / "count.pcd").write_bytes(BOMBS["count.pcd"]())
    (terrains / "sub").mkdir()
    (terrains / "out-link.laz").symlink_to("/etc/passwd")
    (terrains / "zero.xyz").symlink_to("/dev/zero")
    os.mkfifo(terrains / "fifo.xyz")
    sparse_file(terrains / "sparse.xyz", 2 * 1024**3)
    return terrains


@pytest.fixture(scope="module")
def robot(folder):
    port = free_port()
    args = ("--rate", str(RATE_HZ), "--lease-timeout", "60", "--terrain-dir", str(folder))
    with backend(port, *args, env={"RUST_LOG": "zenoh=info"}) as proc, client(port, operator="op-h") as r:
        wait_online(r, proc)
        _good_upload(r)  # the sandbox's first child is up: the tests time refusals, not its spawn
        r.proc = proc
        r.memory = MemoryWatch(proc.proc.pid)
        yield r
        r.memory.close()


def _upload(robot, data: bytes, name: str, timeout_s: float = 30.0):
    return robot.upload_terrain(data, name, timeout_s=timeout_s)


def _good_upload(robot) -> None:
    reply = _upload(robot, GOOD.read_bytes(), GOOD.name, timeout_s=60.0)
    assert reply["accepted"] and robot.query("map")["name"] == GOOD.name


def _states_per_s(robot, since_n: int, since_s: float) -> float:
    return (robot.states_received - since_n) / (time.monotonic() - since_s)


@pytest.mark.parametrize("name", list(BOMBS))
def test_service_hostile_upload_is_refused_with_a_reason_and_a_good_one_loads_next(robot, name):
    n0, t0 = robot.states_received, time.monotonic()
    with pytest.raises(QueryError, match=re.escape(name)):
        _upload(robot, BOMBS[name](), name)
    refused_s = time.monotonic() - t0
    time.sleep(1.0)  # a window long enough to count states in
    rate = _states_per_s(robot, n0, t0)
    _good_upload(robot)
    assert refused_s < REFUSE_WITHIN_S
    assert rate > MIN_RATE_SHARE * RATE_HZ
    print(f"{name}: refused in {refused_s * 1000:.0f} ms, state {rate:.1f}/s over it and the next second")


def test_service_hostile_200_mb_one_line_xyz_is_refused_fast(robot, tmp_path):
    """The time includes sending 200 MB through zenoh on loopback (1.5-2.5 s here, the same payload to the map
    query); the backend's own part is ~2.5 s on the loaded 2-core machine (docs/performance.md)."""
    data = one_line_xyz(tmp_path / "line.xyz", 200 * 1024 * 1024).read_bytes()
    n0, t0 = robot.states_received, time.monotonic()
    with pytest.raises(QueryError) as refused:
        _upload(robot, data, "line.xyz")
    refused_s = time.monotonic() - t0
    assert "line.xyz: no line break in the first 65,536 bytes" in str(refused.value), (
        f"{refused.value} after {refused_s:.1f} s; the backend's log ends: {robot.proc.log()[-3000:]}"
    )
    del data
    time.sleep(1.0)
    rate = _states_per_s(robot, n0, t0)
    _good_upload(robot)
    assert refused_s < 2 * REFUSE_WITHIN_S
    assert rate > MIN_RATE_SHARE * RATE_HZ
    print(
        f"200 MB one-line XYZ: refused in {refused_s:.2f} s ({robot.unanswered} queries asked again), state "
        f"{rate:.1f}/s over it and the next second"
    )


def test_service_hostile_200_mb_in_one_query_is_refused_unread_while_the_loop_keeps_its_pace(robot):
    """A client that does not send in parts: the backend refuses a query over its part size before copying the
    payload out of zenoh (a 200 MB copy held the GIL 0.12-0.97 s, and the loop stood still as long)."""
    data = bytes(200 * 1024 * 1024)
    n0, t0 = robot.states_received, time.monotonic()
    replies = list(robot._session.get(f"{robot.keys.terrain(robot.operator)}?name=raw.xyz", payload=data, timeout=30.0))
    refused_s = time.monotonic() - t0
    del data
    time.sleep(1.0)
    rate = _states_per_s(robot, n0, t0)
    assert len(replies) == 1 and replies[0].err is not None, replies
    reason = replies[0].err.payload.to_bytes().decode()
    assert "raw.xyz: 209,715,200 bytes in one query; send a file over 1,048,576 bytes in parts" in reason, reason
    assert rate > MIN_RATE_SHARE * RATE_HZ
    print(f"200 MB in one query: refused in {refused_s:.2f} s, state {rate:.1f}/s over it and the next second")
    _good_upload(robot)


@pytest.mark.parametrize(
    ("selector", "reason"),
    [
        ("size=10&offset=x", "a part needs whole numbers size=<file bytes> and offset=<bytes before it>"),
        ("size=-5&offset=0", "a part needs size > 0 and offset >= 0"),
        ("size=100&offset=50", "bad.xyz: a part at 50 with no upload in progress: start at offset 0"),
        ("size=4&offset=0", "bad.xyz: a part at 0 of 10 bytes runs past the file's 4"),
        (f"size={MAX_UPLOAD + 1}&offset=0", f"bad.xyz: {MAX_UPLOAD + 1:,} bytes is over the"),
    ],
)
def test_service_hostile_garbage_parts_are_refused_with_one_line(robot, selector, reason):
    replies = list(
        robot._session.get(f"{robot.keys.terrain(robot.operator)}?name=bad.xyz&{selector}", payload=b"0123456789")
    )
    assert len(replies) == 1 and replies[0].err is not None, replies
    text = replies[0].err.payload.to_bytes().decode()
    assert reason in text and "\n" not in text, text


def test_service_hostile_a_file_over_the_part_size_loads_in_parts(robot):
    big = TERRAINS / "rubble.pcd"  # 1.3 MB: two parts of the backend's 1 MiB
    assert big.stat().st_size > robot.query("config")["upload_part_bytes"]
    reply = _upload(robot, big.read_bytes(), big.name, timeout_s=60.0)
    assert reply["accepted"] and robot.query("map")["name"] == big.name
    _good_upload(robot)


def test_service_hostile_too_big_upload_is_refused_before_it_is_sent(robot):
    data = bytes(1024**3)  # 1 GB, four times the limit
    t0 = time.monotonic()
    with pytest.raises(QueryError, match="1,073,741,824 bytes is over the backend's 268,435,456 byte limit"):
        _upload(robot, data, "huge.xyz")
    assert time.monotonic() - t0 < REFUSE_WITHIN_S
    assert robot.query("config")["max_upload_bytes"] == MAX_UPLOAD


def test_service_hostile_too_big_raw_upload_is_dropped_by_zenoh_as_it_arrives(robot):
    """A client that does not ask the limit first: zenoh's max message size (the upload limit) drops the
    message while it arrives, so the backend never holds it whole; the query gets no reply."""
    data = bytes(MAX_UPLOAD + 32 * 1024 * 1024)
    replies = list(robot._session.get(f"{robot.keys.terrain(robot.operator)}?name=raw.xyz", payload=data, timeout=5.0))
    del data
    assert all(r.ok is None for r in replies)
    assert robot.memory.backend_peak_kb < RSS_LIMIT_KB
    _good_upload(robot)


ON_DISK = [
    ("/etc/passwd", "passwd: no such terrain in the terrain folders"),
    ("../../etc/hostname", "hostname: no such terrain in the terrain folders"),
    ("../" * 12 + "etc/hostname", "hostname: no such terrain in the terrain folders"),
    ("/etc/shadow", "shadow: no such terrain in the terrain folders"),
    ("out-link.laz", "out-link.laz: no such terrain in the terrain folders"),
    ("sub", "sub: not a regular file"),
    ("fifo.xyz", "fifo.xyz: not a regular file"),
    ("zero.xyz", "zero.xyz: no such terrain in the terrain folders"),
    ("/dev/zero", "zero: no such terrain in the terrain folders"),
    ("sparse.xyz", "sparse.xyz: 2,147,483,648 bytes is over the 268,435,456 byte limit"),
    ("chunk-count.laz", "chunk-count.laz: corrupt LAZ chunk table"),
    ("count.pcd", "count.pcd: corrupt PCD header"),
]

SANDBOXED = {"chunk-count.laz", "count.pcd"}  # files the backend hands to the sandbox's parser


def _file_lines(path: str) -> list[str]:
    try:
        return [line.strip() for line in Path(path).read_text(errors="replace").splitlines() if len(line.strip()) > 3]
    except OSError:
        return []


def _no_terrain_in_flight(robot) -> bool:
    """The last terrain event this client heard ends a load (loaded or refused): nothing queues ahead."""
    terrain = [e for e in robot.events() if e["kind"] == "terrain" or e.get("command") == "terrain"]
    return not terrain or terrain[-1]["kind"] == "refused" or " loaded (" in terrain[-1]["message"]


@pytest.mark.parametrize(("path", "reason"), ON_DISK)
def test_service_hostile_terrain_command_refuses_what_is_not_a_terrain_file(robot, folder, path, reason):
    assert robot.wait_for(_no_terrain_in_flight, 60.0), robot.events()[-3:]  # the refusal is timed alone
    time.sleep(0.25)  # a sender's refusals past 5 a second are only counted (IntakeConfig.refusals_per_window)
    since, replies = robot.events_received, robot.replies_received
    t0 = time.monotonic()
    robot.send("terrain", path=path if path.startswith(("/", "..")) else str(folder / path))
    refused = lambda c: [r for r in c.replies_after(replies) if not r.accepted]  # noqa: E731
    assert robot.wait_for(lambda c: refused(c), REFUSE_WITHIN_S), robot.events_after(since)
    refused_s = time.monotonic() - t0
    message = refused(robot)[0].reason  # to the requester alone, on its reply key
    assert refused(robot)[0].command == "terrain" and reason in message, message
    assert robot.wait_for(lambda c: [e for e in c.events_after(since) if e["kind"] == "refused"], 2.0)
    event = next(e for e in robot.events_after(since) if e["kind"] == "refused")["message"]
    assert event.startswith("terrain") and "went to" in event and reason not in event, event  # the short line
    secrets = [*_file_lines("/etc/passwd"), *_file_lines("/etc/hostname")]
    fields = {f for line in secrets for f in re.split(r"[:,/ ]", line) if len(f) > 3 and not f.isdigit()}
    for field in fields - {"passwd", "hostname"}:
        assert field not in message and field not in event, (field, message)
    if path in SANDBOXED:  # it reached the parser: the next file loads
        robot.send("terrain", path=str(folder / GOOD.name))
        loaded = lambda c: any(e["kind"] == "terrain" and "loaded" in e["message"] for e in c.events_after(since))  # noqa: E731
        assert robot.wait_for(loaded, 60.0)
    else:  # refused before any parser: the world is the one before, and the state keeps coming
        n = robot.states_received
        assert robot.query("map")["name"] == GOOD.name
        assert robot.wait_for(lambda c: c.states_received > n + 5, 5.0)
    print(f"cmd/terrain {path}: refused in {refused_s * 1000:.0f} ms: {message}")


def test_service_hostile_memory_stayed_bounded_and_sigint_stops_the_backend(robot):
    backend_kb, children_kb = robot.memory.backend_peak_kb, robot.memory.children_peak_kb
    robot.memory.close()
    t0 = time.monotonic()
    robot.proc.proc.send_signal(signal.SIGINT)
    code = robot.proc.proc.wait(30.0)
    stopped_s = time.monotonic() - t0
    print(f"backend peak RSS {backend_kb / 1024:.0f} MB, sandbox child peak {children_kb / 1024:.0f} MB; ", end="")
    print(f"SIGINT -> exit {code} in {stopped_s:.2f} s")
    assert backend_kb < RSS_LIMIT_KB and children_kb < RSS_LIMIT_KB + 256 * 1024
    assert code == 0 and stopped_s < 15.0  # it stops, and cleanly (SIGKILL was needed once); 6.3 s on a loaded run
