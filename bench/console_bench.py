"""Console benchmarks: pose updates delivered to 1 and 10 clients (raw WebSockets, and real chromium pages:
``console_browsers``), console CPU per update, terrain timing.

A real backend runs as a subprocess; the console runs in this process (so its CPU
time can be read); the clients are raw WebSocket connections speaking viser's
wire protocol (zstd-compressed msgpack), which count the frames that carry a
robot pose update. They do not render, so the figures are what the console
delivers, not what a browser's software WebGL can draw. The robot turns in
place meanwhile, so that every state carries a new pose.
"""

from __future__ import annotations

import base64
import contextlib
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import viser
import websockets.sync.client
import zstandard
from console_browsers import browser_delivery_elsewhere  # bench/ is on sys.path: run as bench/run.py or from bench/

from backend.wire.client import RobotClient
from backend.wire.link import LinkOptions
from console.app import Console

TURN_RAD_S = 0.15
WARMUP_S = 3.0
MEASURE_S = 10.0
POSE_KEY = b"batched_positions"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Counter(threading.Thread):
    """One WebSocket client: counts the frames with a pose update, once ``armed``."""

    def __init__(self, url: str, armed: threading.Event, done: threading.Event) -> None:
        super().__init__(daemon=True)
        self.url, self.armed, self.done = url, armed, done
        self.pose_frames = 0
        self.connected = threading.Event()

    def run(self) -> None:
        unzstd = zstandard.ZstdDecompressor()
        protocol = f"viser-v{viser.__version__}"
        origin = websockets.Origin("http://" + self.url.split("://", 1)[1].split("/", 1)[0])  # the page's own
        with websockets.sync.client.connect(self.url, subprotocols=[protocol], max_size=None,  # type: ignore[list-item]
                                            origin=origin) as ws:  # fmt: skip
            self.connected.set()
            while not self.done.is_set():
                try:
                    frame = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                if not isinstance(frame, bytes):
                    continue
                inner_len = int.from_bytes(frame[:8], "little")
                packed_len = int.from_bytes(frame[8:16], "little")
                inner = unzstd.decompress(frame[16 : 16 + packed_len], max_output_size=inner_len)
                if self.armed.is_set() and POSE_KEY in inner:
                    self.pose_frames += 1


@contextlib.contextmanager
def _turning(endpoint: str) -> Iterator[None]:
    """The robot turns in place (TURN_RAD_S, commanded at 10 Hz by a client of its own) while the delivery is
    measured. Viser sends a pose only when it changed, so a robot standing still gets fewer pose frames than
    scene updates (measured: 18.7 of the 30 per second): that is no lost frame."""
    stop = threading.Event()
    with RobotClient(LinkOptions(connect=(endpoint,)), operator="bench-turn") as robot:

        def drive() -> None:
            while not stop.wait(0.1):
                robot.drive(yaw_rate_rad_s=TURN_RAD_S)

        driver = threading.Thread(target=drive, daemon=True)
        driver.start()
        try:
            yield
        finally:
            stop.set()
            driver.join(2.0)
            robot.drive()
            robot.send("lease", action="release")  # the terrain timing's console commands next


def _deliver(console: Console, n_clients: int) -> dict[str, float]:
    armed, done = threading.Event(), threading.Event()
    clients = [_Counter(f"ws://127.0.0.1:{console.port}", armed, done) for _ in range(n_clients)]
    for c in clients:
        c.start()
        c.connected.wait(10.0)
    time.sleep(WARMUP_S)
    updates0, cpu0, loop_cpu0 = console.scene.updates, time.process_time(), console.scene_update_cpu_s
    armed.set()
    t0 = time.monotonic()
    time.sleep(MEASURE_S)
    armed.clear()
    elapsed = time.monotonic() - t0
    updates, cpu = console.scene.updates - updates0, time.process_time() - cpu0
    loop_cpu = console.scene_update_cpu_s - loop_cpu0
    done.set()
    for c in clients:
        c.join(5.0)
    rates = [c.pose_frames / elapsed for c in clients]
    return {
        "clients": n_clients,
        "scene_updates_per_s": updates / elapsed,
        "pose_updates_per_s_per_client_mean": float(np.mean(rates)),
        "pose_updates_per_s_per_client_min": float(np.min(rates)),
        "console_cpu_per_update_ms": cpu / max(updates, 1) * 1e3,
        "scene_update_cpu_per_update_ms": loop_cpu / max(updates, 1) * 1e3,
        "console_cpu_fraction": cpu / elapsed,
    }


def _terrain(console: Console) -> dict[str, Any]:
    """Upload round trip (the backend refuses uploads until terrain loading lands) and the console's draw."""
    payload = (b"# .PCD v0.7\nFIELDS x y z\n" + b"0.1 0.2 0.3\n" * 80_000)[:1_000_000]
    t0 = time.perf_counter()
    try:
        reply: Any = console.robot.upload_terrain(payload, "bench.pcd", timeout_s=30.0)
    except Exception as err:  # the refusal comes back as an error reply
        reply = str(err)
    upload_s = time.perf_counter() - t0
    rows = cols = 200
    y, x = np.mgrid[0:rows, 0:cols] * 0.02
    heights = (0.05 * np.sin(x * 3) * np.cos(y * 2)).astype("<f4")  # a "map" message (docs/protocol.md)
    grid = {"kind": "grid", "resolution_m": 0.02, "origin_xy_m": [-2.0, -2.0], "shape": [rows, cols],
            "dtype": "<f4", "heights_b64": base64.b64encode(heights.tobytes()).decode()}  # fmt: skip
    t1 = time.perf_counter()
    with console.server.atomic():
        console.scene.set_terrain(grid)
    console.server.flush()
    draw_s = time.perf_counter() - t1
    with console.server.atomic():
        console.scene.set_terrain({"kind": "flat"})
    out = {
        "upload_1mb_round_trip_s": upload_s,
        "upload_reply": str(reply)[:120],
        "draw_200x200_grid_s": draw_s,
    }
    scan = Path(__file__).resolve().parents[2] / "shared" / "lidar" / "octomap_scan.xyz"
    if scan.is_file():
        out["octomap"] = _real_scan_shown(console, scan)
    return out


def _real_scan_shown(console: Console, path: Path) -> dict[str, Any]:
    """A real scan's upload to shown: the backend's load (parse, map, start poses, world) and reply, the map
    query, and the console's draw of terrain, overview and start poses, sent to the browsers."""
    data = path.read_bytes()
    t0 = time.perf_counter()
    reply = console.robot.upload_terrain(data, path.name, timeout_s=60.0)
    t1 = time.perf_counter()
    new_map = console.robot.query("map", timeout_s=60.0)
    t2 = time.perf_counter()
    with console.server.atomic():
        console.scene.set_terrain(new_map)
        console.loads.draw_overlay(new_map.get("overview"), new_map.get("start_poses") or [], new_map)
    console.server.flush()
    t3 = time.perf_counter()
    return {"bytes": len(data), "load_and_reply_s": t1 - t0, "map_query_s": t2 - t1, "draw_s": t3 - t2,
            "upload_to_shown_s": t3 - t0, "backend_load_s": reply.get("load_s"),
            "start_poses": len(new_map.get("start_poses") or [])}  # fmt: skip


def run_console_bench() -> dict[str, Any]:
    zenoh_port, web_port = _free_port(), _free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    backend = subprocess.Popen(
        [sys.executable, "-m", "backend.cli", "backend", "--listen", endpoint],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    stop = threading.Event()
    try:
        with Console(LinkOptions(connect=(endpoint,)), port=web_port) as console:
            loop = threading.Thread(target=console.run, args=(stop,), daemon=True)
            loop.start()
            deadline = time.monotonic() + 90.0
            while not (console._have_robot and console.state is not None) and time.monotonic() < deadline:
                time.sleep(0.2)
            if console.state is None:
                raise RuntimeError("the backend did not come online")
            with _turning(endpoint):  # every part of the robot moves in every state
                out = {"deliver": [_deliver(console, n) for n in (1, 10)]}
                out["browsers"] = [
                    browser_delivery_elsewhere(console.url, n, lambda: console.scene.updates) for n in (1, 10)
                ]
            out["terrain"] = _terrain(console)
            out["backend_rtf"] = console.state.get("rtf")
            stop.set()
            loop.join(5.0)
            return out
    finally:
        stop.set()
        backend.terminate()
        backend.wait(15.0)


def console_markdown(results: dict[str, Any]) -> list[str]:
    lines = [
        "",
        "| console, clients | scene updates/s | pose updates/s per client (mean, min) | console CPU per update | "
        "of which scene posing | console CPU |",
        "|---|---|---|---|---|---|",
    ]
    for d in results["deliver"]:
        lines.append(
            f"| {d['clients']} | {d['scene_updates_per_s']:.1f} | {d['pose_updates_per_s_per_client_mean']:.1f}, "
            f"{d['pose_updates_per_s_per_client_min']:.1f} | {d['console_cpu_per_update_ms']:.2f} ms | "
            f"{d['scene_update_cpu_per_update_ms']:.2f} ms | {100 * d['console_cpu_fraction']:.0f} % |"
        )
    lines += [
        "",
        "| console, real browsers (chromium pages) | scene updates/s | pose updates/s per page (mean, min) | each |",
        "|---|---|---|---|",
    ]
    for b in results.get("browsers", []):
        each = ", ".join(f"{r:.1f}" for r in b["pose_updates_per_s_per_page"])
        lines.append(f"| {b['pages']} | {b['scene_updates_per_s']:.1f} | {b['mean']:.1f}, {b['min']:.1f} | {each} |")
    t = results["terrain"]
    lines += [
        "",
        "| terrain | value |",
        "|---|---|",
        f"| 1 MB upload to the backend's reply | {1e3 * t['upload_1mb_round_trip_s']:.0f} ms |",
        f"| draw a 200 x 200 height grid (mesh + send) | {1e3 * t['draw_200x200_grid_s']:.0f} ms |",
    ]
    o = t.get("octomap")
    if o is not None:
        lines.append(
            f"| octomap_scan.xyz ({o['bytes'] / 1e6:.1f} MB) upload to shown: backend load + reply, map, draw | "
            f"{o['upload_to_shown_s']:.2f} s ({o['load_and_reply_s']:.2f} + {o['map_query_s']:.2f} + "
            f"{o['draw_s']:.2f} s; {o['start_poses']} start poses) |"
        )
    return lines


if __name__ == "__main__":
    import json

    res = run_console_bench()
    print(json.dumps(res, indent=2))
    print("\n".join(console_markdown(res)))
