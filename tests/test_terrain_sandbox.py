"""The terrain sandbox (a spawned, resource-limited parser process) and the readers' header checks: crafted
files are refused with a reason, a parser that crashes, overruns or hangs costs one refusal, and the next file
loads."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from backend.loading.sandbox import MIB, SandboxedLoader, SandboxLimits
from backend.perception.readers import TerrainError, read_points
from backend.world.ground import GroundGrid, ground_from_file
from tests.hostile_files import BOMBS, GOOD

GOOD_BYTES = GOOD.read_bytes()
# The goal is 5 s (docs/performance.md has the figures); the bound holds on a 2-core machine shared with other
# suites, where a refusal that waits for a fresh child (after a crash) took up to 7 s, and the 10 s wall limit's
# refusal 22.8 s (its fresh child's spawn, on an overloaded run).
BOUND_S = 30.0


@pytest.fixture(scope="module")
def sandbox():
    loader = SandboxedLoader(ground_from_file)
    loader(GOOD_BYTES, GOOD.name)
    yield loader
    loader.close()


@pytest.mark.parametrize("name", [n for n in BOMBS if n != "chunk-table.laz"])  # that one panics lazrs in-process
def test_readers_header_bombs_are_refused_before_any_allocation(name):
    t0 = time.monotonic()
    with pytest.raises(TerrainError, match=name.replace(".", r"\.")):
        read_points(BOMBS[name](), name)
    assert time.monotonic() - t0 < 2.0  # before any allocation: a header read (0.51 s once on a saturated machine)


@pytest.mark.parametrize("name", list(BOMBS))
def test_sandbox_refuses_each_crafted_file_and_loads_the_next_good_one(sandbox, name):
    t0 = time.monotonic()
    with pytest.raises(ValueError, match=name.replace(".", r"\.")) as refused:
        sandbox(BOMBS[name](), name)
    refused_s = time.monotonic() - t0
    grid = sandbox(GOOD_BYTES, GOOD.name)
    assert isinstance(grid, GroundGrid) and grid.shape == (152, 202)
    assert refused_s < BOUND_S, refused_s
    print(f"{name}: refused in {refused_s * 1000:.0f} ms: {refused.value}")


def test_sandbox_a_rust_panic_is_one_refusal(sandbox):
    with pytest.raises(ValueError, match="crashed \\(PanicException\\)"):
        sandbox(BOMBS["chunk-table.laz"](), "chunk-table.laz")
    assert sandbox(GOOD_BYTES, GOOD.name).shape == (152, 202)


# Loaders that misbehave, at module level so that the spawned child can import them.


def hog_memory(data: bytes, filename: str) -> GroundGrid:
    blocks = [np.ones(64 * MIB // 8) for _ in range(64)]  # 4 GiB, touched
    raise AssertionError(len(blocks))


def abort(data: bytes, filename: str) -> GroundGrid:
    os.abort()  # what a Rust allocation failure does


def spin(data: bytes, filename: str) -> GroundGrid:
    while True:
        pass


def hang(data: bytes, filename: str) -> GroundGrid:
    time.sleep(3600.0)
    raise AssertionError


def by_name(data: bytes, filename: str, roi_m=None, progress=None) -> GroundGrid:
    """Misbehaves as the file name says, else loads."""
    misbehaviour = {"hog": hog_memory, "abort": abort, "spin": spin, "hang": hang}.get(filename.split(".")[0])
    if misbehaviour is not None:
        return misbehaviour(data, filename)
    return ground_from_file(data, filename, roi_m, progress=progress)


@pytest.fixture(scope="module")
def strict():
    # 2 s of CPU against 10 s of wall time: the spinning child runs out of CPU first as long as it gets a fifth
    # of a core (a loaded 2-core machine gave it less than 0.4)
    loader = SandboxedLoader(by_name, SandboxLimits(memory_bytes=512 * MIB, cpu_s=2, wall_s=10.0))
    loader(GOOD_BYTES, GOOD.name)  # the first child is up: the tests time refusals, not spawns
    yield loader
    loader.close()


@pytest.mark.parametrize(
    ("name", "reason"),
    [
        ("hog.xyz", "more than the 512 MiB parse limit"),
        ("abort.xyz", "crashed \\(signal SIGABRT\\)"),
        ("spin.xyz", "ran out of its CPU time"),
        ("hang.xyz", "longer than 10 s"),
    ],
)
def test_sandbox_a_parser_over_its_limits_is_stopped_and_the_next_file_loads(strict, name, reason):
    t0 = time.monotonic()
    with pytest.raises(ValueError, match=reason):
        strict(b"1 2 3\n", name)
    assert time.monotonic() - t0 < BOUND_S
    assert strict(GOOD_BYTES, GOOD.name).shape == (152, 202)


def test_sandbox_close_ends_a_parse_in_progress_at_once():
    loader = SandboxedLoader(by_name, SandboxLimits(wall_s=3600.0))
    outcome: list[str] = []

    def call() -> None:
        try:
            loader(b"1 2 3\n", "hang.xyz")
        except ValueError as err:
            outcome.append(str(err))

    worker = threading.Thread(target=call)
    worker.start()
    time.sleep(3.0)  # the child is warm (spawned in the constructor) and parsing by now
    t0 = time.monotonic()
    loader.close()
    worker.join(5.0)
    assert not worker.is_alive() and outcome, "close did not end the call"
    assert time.monotonic() - t0 < 3.0
    with pytest.raises(ValueError, match="shut down"):
        loader(GOOD_BYTES, GOOD.name)


def test_sandbox_keeps_a_warm_child_so_a_load_costs_no_spawn(sandbox):
    spawns = sandbox.spawns
    t0 = time.monotonic()
    sandbox(GOOD_BYTES, GOOD.name)
    warm_s = time.monotonic() - t0
    t0 = time.monotonic()
    ground_from_file(GOOD_BYTES, GOOD.name)
    in_process_s = time.monotonic() - t0
    assert sandbox.spawns == spawns
    assert sandbox.last_spawn_s is not None
    print(f"spawn {sandbox.last_spawn_s:.2f} s; bricks.laz warm {warm_s * 1000:.0f} ms, ", end="")
    print(f"in-process {in_process_s * 1000:.0f} ms")


def test_terrain_worker_closes_at_once_with_a_parse_hung_and_a_job_queued_and_answers_both(geom):
    from backend.loading.worker import TerrainJob, TerrainWorker
    from backend.world.sim import SimConfig

    worker = TerrainWorker(geom, SimConfig(), SandboxedLoader(by_name, SandboxLimits(wall_s=3600.0)))
    replies: list[tuple[str, bool, str]] = []
    for name in ("hang.xyz", "queued.xyz"):
        job = TerrainJob(name, b"1 2 3\n", None, None, lambda ok, body, n=name: replies.append((n, ok, body["reason"])))
        assert worker.submit(job) is None
    time.sleep(3.0)  # the first is parsing (hung) by now, the second waits
    t0 = time.monotonic()
    worker.close()
    assert time.monotonic() - t0 < 3.0
    assert sorted(n for n, ok, _ in replies if not ok) == ["hang.xyz", "queued.xyz"], replies
    assert all("shutting down" in reason for _, _, reason in replies)
