"""Service benchmarks behind ``make bench``: a real backend process, real Zenoh sessions on loopback.

Writes bench/service_results.json and prints Markdown tables. The baseline is a
bare Zenoh put -> subscriber hop of a state-sized payload between two sessions
of this process over loopback TCP, measured in the same run.

- state latency: backend wall-clock when a state message is made (its
  ``wall_s``) to its arrival in a subscriber of this process, at 50 and 200 Hz;
- command to effect: a velocity command's ``stamp_s`` to the arrival of the
  first state whose ``velocity_stamp_s`` echoes it (the loop has applied it);
- loop deadline misses and real-time factor with 1 and then 11 subscribers.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from backend.wire.client import RobotClient
from backend.wire.link import LinkOptions, open_session

RESULTS = Path(__file__).with_name("service_results.json")
STATE_BYTES = 4800


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _percentiles(values_s: list[float]) -> dict[str, float]:
    ms = np.array(values_s) * 1e3
    return {"p50_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "n": len(ms)}


def bare_zenoh_latency(seconds: float = 5.0, rate_hz: float = 200.0) -> dict[str, float]:
    """Put -> callback of a state-sized payload between two sessions (loopback TCP), the baseline."""
    port = _port()
    received: list[float] = []

    def arrived(sample: zenoh.Sample) -> None:
        received.append(time.time() - float(sample.payload.to_bytes()[:20]))

    with (
        open_session(LinkOptions(listen=(f"tcp/127.0.0.1:{port}",))) as pub_session,
        open_session(LinkOptions(connect=(f"tcp/127.0.0.1:{port}",))) as sub_session,
    ):
        sub = sub_session.declare_subscriber("bench/latency", arrived)
        pub = pub_session.declare_publisher("bench/latency")
        time.sleep(0.5)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            pub.put(f"{time.time():20.6f}".encode() + b"x" * (STATE_BYTES - 20))
            time.sleep(1.0 / rate_hz)
        time.sleep(0.2)
        sub.undeclare()
        pub.undeclare()
    return _percentiles(received)


BASELINE_TREE: str | None = None  # another checkout whose backend runs too (``--baseline``), e.g. main


class _Backend:
    def __init__(self, port: int, rate_hz: float, tree: str | None = None) -> None:
        args = ["backend", "--listen", f"tcp/127.0.0.1:{port}", "--rate", str(rate_hz)]
        self.proc = subprocess.Popen([sys.executable, "-m", "backend.cli", *args], stdout=subprocess.DEVNULL, cwd=tree)

    def __enter__(self) -> _Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.proc.terminate()
        self.proc.wait(20)


def _client(port: int, on_state=None) -> RobotClient:
    return RobotClient(LinkOptions(connect=(f"tcp/127.0.0.1:{port}",)), "hexapod", on_state=on_state)


def _wait_online(robot: RobotClient) -> None:
    if not robot.wait_for(lambda c: c.online and c.state is not None, 60.0):
        raise RuntimeError("backend did not come up")
    time.sleep(1.0)


def state_latency(rate_hz: float, seconds: float = 8.0, tree: str | None = None) -> dict[str, float]:
    port = _port()
    latencies: list[float] = []
    measuring = threading.Event()

    def on_state(state: dict) -> None:
        if measuring.is_set():
            latencies.append(time.time() - state["wall_s"])

    with _Backend(port, rate_hz, tree), _client(port, on_state) as robot:
        _wait_online(robot)
        n0 = robot.states_received
        measuring.set()
        t0 = time.monotonic()
        time.sleep(seconds)
        measuring.clear()
        rate = (robot.states_received - n0) / (time.monotonic() - t0)
    return {**_percentiles(latencies), "delivered_hz": rate}


def command_to_effect(seconds: float = 15.0, tree: str | None = None) -> dict[str, float]:
    """At 200 Hz state, a velocity command every 50 ms: its stamp to the first state that echoes it
    (``to_state_made``: to that state's ``wall_s``, the part spent before the state left the backend)."""
    port = _port()
    sent: dict[float, float] = {}
    delays: list[float] = []
    in_backend: list[float] = []  # the stamp to the backend's making of the state that echoes it

    def on_state(state: dict) -> None:
        stamp = state.get("velocity_stamp_s")
        if stamp in sent:
            delays.append(time.time() - sent.pop(stamp))
            in_backend.append(state["wall_s"] - stamp)

    with _Backend(port, 200.0, tree), _client(port, on_state) as robot:
        _wait_online(robot)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            stamp = time.time()
            sent[stamp] = stamp
            robot.send("velocity", vx_mps=0.05, stamp_s=stamp)
            time.sleep(0.05)
    return {**_percentiles(delays), "to_state_made": _percentiles(in_backend)}


def loop_with_subscribers(extra: int = 10, seconds: float = 10.0) -> dict[str, dict[str, float]]:
    port = _port()
    out = {}
    with _Backend(port, 50.0), _client(port) as robot:
        _wait_online(robot)
        for label, n in (("1_subscriber", 0), (f"{extra + 1}_subscribers", extra)):
            others = [_client(port) for _ in range(n)]
            try:
                for other in others:
                    other.wait_for(lambda c: c.state is not None, 20.0)
                misses0, t_sim0, t0 = robot.state["deadline_misses"], robot.state["t_s"], time.monotonic()
                rtfs = []
                while time.monotonic() - t0 < seconds:
                    time.sleep(0.5)
                    rtfs.append(robot.state["rtf"])
                elapsed = time.monotonic() - t0
                ticks = (robot.state["t_s"] - t_sim0) / 0.002
                misses = robot.state["deadline_misses"] - misses0
                out[label] = {
                    "deadline_misses": misses,
                    "miss_fraction": misses / max(ticks, 1.0),
                    "rtf_median": float(np.median(rtfs)),
                    "sim_per_wall": (robot.state["t_s"] - t_sim0) / elapsed,
                    "delivered_hz_each": min(o.states_received for o in others) / elapsed if others else None,
                }
            finally:
                for other in others:
                    other.close()
    return out


def loop_overhead(ticks: int = 1500) -> dict[str, float]:
    """Backend.tick (inbox, timers, controller, simulation, hand-off to the publisher at 50 Hz) against
    the bare controller + simulation tick, interleaved in this process."""
    from backend.control.controller import Command, Controller
    from backend.service.backend import Backend, ServiceConfig
    from backend.world.sim import SimRobot
    from robot_model import REFERENCE

    sim, controller = SimRobot(REFERENCE), Controller(REFERENCE)
    frame = sim.read()
    controller.reset(frame)
    command = Command(0.15)
    bare, service = [], []
    with Backend(ServiceConfig(speed=None), LinkOptions(listen=(f"tcp/127.0.0.1:{_port()}",))) as backend:
        backend._command = command  # walk, as the bare loop does
        for _ in range(ticks):
            t0 = time.perf_counter()
            actuators, _ = controller.step(frame, command)
            frame = sim.step(actuators)
            t1 = time.perf_counter()
            backend.tick()
            service.append(time.perf_counter() - t1)
            bare.append(t1 - t0)
    b, s_ = float(np.median(bare)) * 1e6, float(np.median(service)) * 1e6
    return {"bare_tick_us": b, "service_tick_us": s_, "ratio_service_to_bare": s_ / b}


def markdown(results: dict) -> str:
    base = results["baseline_bare_zenoh"]
    lines = ["| service benchmark | p50 | p99 | ratio p50 to bare Zenoh |", "|---|---|---|---|"]
    rows = [("state_latency_50hz", "state latency, 50 Hz"), ("state_latency_200hz", "state latency, 200 Hz"),
            ("command_to_effect", "command to effect (200 Hz state)")]  # fmt: skip
    rows += [(f"baseline_{key}", f"{label}: baseline backend") for key, label in rows if f"baseline_{key}" in results]
    for key, label in rows:
        r = results[key]
        lines.append(f"| {label} | {r['p50_ms']:.2f} ms | {r['p99_ms']:.2f} ms | {r['p50_ms'] / base['p50_ms']:.1f}x |")
        made = r.get("to_state_made")
        if made is not None:
            lines.append(f"| {label}: to the state's making | {made['p50_ms']:.2f} ms | {made['p99_ms']:.2f} ms | |")
    lines.append(
        f"| baseline: bare Zenoh hop, {STATE_BYTES} B | {base['p50_ms']:.2f} ms | {base['p99_ms']:.2f} ms | 1 |"
    )
    after = results.get("baseline_bare_zenoh_after")
    if after is not None:
        lines.append(f"| bare Zenoh hop again, at the end | {after['p50_ms']:.2f} ms | {after['p99_ms']:.2f} ms | |")
    if "loop_with_subscribers" not in results:
        return "\n".join(lines)
    lines += [
        "",
        "| subscribers | deadline misses | of ticks | RTF (median) | simulated / wall s |",
        "|---|---|---|---|---|",
    ]
    for label, r in results["loop_with_subscribers"].items():
        lines.append(
            f"| {label.replace('_', ' ')} | {r['deadline_misses']} | {r['miss_fraction']:.2%} | "
            f"{r['rtf_median']:.3f} | {r['sim_per_wall']:.3f} |"
        )
    return "\n".join(lines)


def main() -> int:
    """``python bench/service.py [--baseline TREE] [--quick]``: TREE's backend (another checkout, e.g. main) is
    measured too, each figure right before this tree's; ``--quick`` leaves out the loop benchmarks."""
    tree = sys.argv[sys.argv.index("--baseline") + 1] if "--baseline" in sys.argv else None
    results: dict = {"baseline_bare_zenoh": bare_zenoh_latency(), "load_before": os.getloadavg()[0]}
    for key, measure in (
        ("state_latency_50hz", lambda t: state_latency(50.0, tree=t)),
        ("state_latency_200hz", lambda t: state_latency(200.0, tree=t)),
        ("command_to_effect", lambda t: command_to_effect(tree=t)),
    ):
        if tree is not None:
            results[f"baseline_{key}"] = {**measure(tree), "tree": tree}
        results[key] = measure(None)
    results["baseline_bare_zenoh_after"] = bare_zenoh_latency()
    if "--quick" not in sys.argv:
        results["loop_overhead"] = loop_overhead()
        results["loop_with_subscribers"] = loop_with_subscribers()
    results |= {"load_after": os.getloadavg()[0], "date": time.strftime("%Y-%m-%d %H:%M")}
    RESULTS.write_text(json.dumps(results, indent=2))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
