"""The cost of recording (issue 28), behind ``make bench``: one backend in this process, walking (tripod,
0.1 m/s, driven over Zenoh on loopback at 10 Hz), its tick timed with the recording off and on in
alternating phases (same process, same backend: the recorder is swapped in and out between phases).

Prints and writes bench/recording_results.json: mean and p99 tick duration off and on, their difference as a
share of the 2 ms tick (goal < 5 %), the producer's cost per call (what the tick and the publisher pay per
message handed over), and the file size per minute at the default state rate (50 Hz).
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))  # the repo root

from backend.recording.channels import Topic
from backend.recording.tap import NO_RECORDING
from backend.recording.writer import Recorder
from backend.service.backend import Backend, ServiceConfig
from backend.wire.client import RobotClient
from backend.wire.link import LinkOptions
from tests.procs import free_port

RESULTS = Path(__file__).with_name("recording_results.json")
PHASE_S = 3.0
ROUNDS = 8  # short phases, alternating: a busy machine's load drifts slower than a round
DT_S = 0.002


def _timed(backend: Backend, durations: list[tuple[float, float]]) -> None:
    """Each tick's (wall, CPU) duration [s]: CPU time is the loop thread's own, so other processes on a busy
    machine do not count; wall time includes waiting for the GIL (the writer thread's cost to the tick)."""
    tick = backend.tick

    def timed() -> None:
        t0, c0 = time.perf_counter(), time.thread_time()
        tick()
        durations.append((time.perf_counter() - t0, time.thread_time() - c0))

    backend.tick = timed  # type: ignore[method-assign]


def _set_recording(backend: Backend, tap) -> None:
    backend._recording.current = tap  # the backend's SwitchTap, as the record command swaps it


def _producer_cost_us(path: Path) -> float:
    """Mean cost of one hand-over (a state's bytes) to a recorder [us]."""
    data = b"x" * 4800
    with Recorder(path, robot_id="hexapod", source="bench") as recorder:
        t0 = time.perf_counter()
        for _ in range(2000):
            recorder.put(Topic.EVENTS, data)
        return (time.perf_counter() - t0) / 2000 * 1e6


def main() -> None:
    port = free_port()
    results: dict = {"phase_s": PHASE_S, "rounds": ROUNDS}
    with TemporaryDirectory() as tmp:
        backend = Backend(ServiceConfig(), LinkOptions(listen=(f"tcp/127.0.0.1:{port}",)))
        durations: list[tuple[float, float]] = []
        _timed(backend, durations)
        stop = threading.Event()
        loop = threading.Thread(target=backend.run, args=(stop,), name="loop")
        loop.start()
        off: list[tuple[float, float]] = []
        on: list[tuple[float, float]] = []
        recorded_bytes, recorded_s, dropped, writer_cpu_s = 0, 0.0, 0, 0.0
        try:
            with RobotClient(LinkOptions(connect=(f"tcp/127.0.0.1:{port}",)), operator="bench") as robot:
                robot.wait_for(lambda c: c.state is not None, 30.0)

                def drive(seconds: float) -> None:
                    t0 = time.monotonic()
                    while time.monotonic() - t0 < seconds:
                        robot.drive(0.1)
                        time.sleep(0.1)

                drive(3.0)  # walking
                for i in range(ROUNDS):
                    durations.clear()
                    drive(PHASE_S)
                    off += durations
                    path = Path(tmp) / f"bench-{i}.mcap"
                    recorder = Recorder(path, robot_id="hexapod", source="bench")
                    recorder.put(Topic.CONFIG, backend._config_bytes)
                    recorder.put(Topic.DESCRIPTION, backend._description)
                    durations.clear()
                    _set_recording(backend, recorder)
                    t0 = time.monotonic()
                    drive(PHASE_S)
                    _set_recording(backend, NO_RECORDING)
                    recorded_s += time.monotonic() - t0
                    on += durations
                    recorder.close()
                    recorded_bytes += path.stat().st_size
                    dropped += recorder.dropped
                    writer_cpu_s += recorder.writer_cpu_s
                robot.drive()
        finally:
            stop.set()
            loop.join()
            backend.close()
        results["producer_us_per_message"] = round(_producer_cost_us(Path(tmp) / "producer.mcap"), 2)
    off_ms, on_ms = np.array(off) * 1e3, np.array(on) * 1e3  # (ticks, 2): wall, CPU
    results |= {
        "tick_wall_median_ms": {"off": round(np.median(off_ms[:, 0]), 4), "on": round(np.median(on_ms[:, 0]), 4)},
        "tick_wall_p99_ms": {
            "off": round(np.percentile(off_ms[:, 0], 99), 4),
            "on": round(np.percentile(on_ms[:, 0], 99), 4),
        },
        "tick_cpu_mean_ms": {"off": round(off_ms[:, 1].mean(), 4), "on": round(on_ms[:, 1].mean(), 4)},
        "cost_share_of_tick": round((on_ms[:, 1].mean() - off_ms[:, 1].mean()) / (DT_S * 1e3), 4),
        "wall_share_of_tick": round((np.median(on_ms[:, 0]) - np.median(off_ms[:, 0])) / (DT_S * 1e3), 4),
        "mb_per_minute": round(recorded_bytes / 1e6 / recorded_s * 60.0, 2),
        "dropped": dropped,
        "writer_cpu_share": round(writer_cpu_s / recorded_s, 4),  # of one core, while recording
    }
    RESULTS.write_text(json.dumps(results, indent=1))
    c, m, p = results["tick_cpu_mean_ms"], results["tick_wall_median_ms"], results["tick_wall_p99_ms"]
    print("| recording | tick CPU mean | tick wall median | tick wall p99 |")
    print("|---|---|---|---|")
    for phase in ("off", "on"):
        print(f"| {phase} | {c[phase]:.3f} ms | {m[phase]:.3f} ms | {p[phase]:.3f} ms |")
    print(f"cost: CPU {results['cost_share_of_tick']:+.1%}, wall median {results['wall_share_of_tick']:+.1%} of the "
          "2 ms tick (goal < 5 %); "
          f"{results['producer_us_per_message']} us per message handed over; "
          f"{results['mb_per_minute']} MB per minute at 50 Hz; {dropped} dropped; writer thread "
          f"{results['writer_cpu_share']:.1%} of a core")  # fmt: skip


if __name__ == "__main__":
    main()
