"""A 200 MB one-line XYZ upload (issue 26), behind ``make bench``: a real backend process on loopback, against
the bare zenoh query of the same 200 MB to a queryable that refuses at once, in the same run.

``python bench/upload.py [RUNS]`` prints a Markdown table and writes bench/upload_results.json: per run the
bare hop's time, the backend's refusal time and reason, its peak RSS (VmHWM), the state rate over the
refusal and the next second (counted by another operator's client in a process of its own), and the time of a
good upload right after. Goals: refused within 5 s, RSS never above 1 GB, state rate >= 90 %, the good upload
loads.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parents[1]))  # the repo root: tests.procs and tests.hostile_files

import numpy as np
import zenoh

from backend.wire.client import QueryError, RobotClient
from backend.wire.link import LinkOptions, open_session
from tests.hostile_files import GOOD, one_line_xyz
from tests.procs import backend, free_port, wait_online

RESULTS = Path(__file__).with_name("upload_results.json")
RATE_HZ = 50.0
WATCH_S = 30.0  # the watcher counts this long (more than any refusal here takes, plus its second)
SIZE_BYTES = 200 * 1024 * 1024


def bare_hop_s(data: bytes) -> float:
    """The same payload as a zenoh query between two sessions of this process, refused at once."""
    port = free_port()

    def refuse(query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        query.reply_err(f"{len(payload)} bytes refused".encode())

    with (
        open_session(LinkOptions(listen=(f"tcp/127.0.0.1:{port}",), max_message_bytes=300 * 1024 * 1024)) as server,
        open_session(LinkOptions(connect=(f"tcp/127.0.0.1:{port}",))) as caller,
    ):
        queryable = server.declare_queryable("bench/upload", refuse)
        time.sleep(0.5)
        t0 = time.monotonic()
        replies = list(caller.get("bench/upload", payload=data, timeout=60.0))
        took = time.monotonic() - t0
        assert replies and replies[0].err is not None
        queryable.undeclare()
    return took


def _peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _watch_states(port: int, seconds: float, out: Any) -> None:
    """Another operator's view (a process of its own): the arrival times [monotonic s] of the states it gets
    over ``seconds``, after putting "ready"."""
    arrivals: list[float] = []
    link = LinkOptions(connect=(f"tcp/127.0.0.1:{port}",))
    with RobotClient(link, operator="watcher", on_state=lambda _: arrivals.append(time.monotonic())) as watcher:
        watcher.wait_for(lambda c: c.state is not None, 30.0)
        out.put("ready")
        time.sleep(seconds)
    out.put(list(arrivals))


def backend_refusal(data: bytes) -> dict:
    """The refusal as the uploader sees it; the state rate over the refusal and the next second as another
    operator sees it (in its own process: the uploader's own reception shares its process with the upload)."""
    port = free_port()
    link = LinkOptions(connect=(f"tcp/127.0.0.1:{port}",))
    context = multiprocessing.get_context("spawn")
    out = context.Queue()
    with backend(port, "--rate", str(RATE_HZ)) as proc, RobotClient(link, operator="op-up") as robot:
        wait_online(robot, proc)
        robot.upload_terrain(GOOD.read_bytes(), GOOD.name, timeout_s=60.0)  # the sandbox child is warm
        watcher = context.Process(target=_watch_states, args=(port, WATCH_S, out), name="bench-watcher")
        watcher.start()
        assert out.get(timeout=60.0) == "ready"
        rss0 = _peak_rss_mb(proc.proc.pid)
        t0 = time.monotonic()
        try:
            robot.upload_terrain(data, "line.xyz", timeout_s=60.0)
            reason = "accepted?"
        except QueryError as err:
            reason = str(err)
        refused_s = time.monotonic() - t0
        arrivals = np.array(out.get(timeout=WATCH_S + 60.0))
        watcher.join(10.0)
        window_s = refused_s + 1.0
        rate = float(((arrivals >= t0) & (arrivals < t0 + window_s)).sum()) / window_s / RATE_HZ
        t1 = time.monotonic()
        good = robot.upload_terrain(GOOD.read_bytes(), GOOD.name, timeout_s=60.0)
        return {
            "refused_s": round(refused_s, 2),
            "reason": reason,
            "backend_peak_rss_mb_before": round(rss0),
            "backend_peak_rss_mb": round(_peak_rss_mb(proc.proc.pid)),
            "state_rate_share": round(rate, 3),
            "good_upload_s": round(time.monotonic() - t1, 2),
            "good_upload_accepted": bool(good.get("accepted")),
        }


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    with tempfile.TemporaryDirectory() as tmp:
        data = one_line_xyz(Path(tmp) / "line.xyz", SIZE_BYTES).read_bytes()
    results = []
    for _ in range(runs):
        bare = bare_hop_s(data)
        results.append({"bare_hop_s": round(bare, 2), **backend_refusal(data), "load": round(os.getloadavg()[0], 1)})
    RESULTS.write_text(json.dumps(results, indent=1))
    print("| bare zenoh hop | refused in | backend peak RSS | state rate | good upload after | load | reason |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r['bare_hop_s']} s | {r['refused_s']} s | {r['backend_peak_rss_mb']} MB | "
            f"{r['state_rate_share']:.0%} | {r['good_upload_s']} s ({r['good_upload_accepted']}) | {r['load']} | "
            f"{r['reason'][:90]} |"
        )


if __name__ == "__main__":
    main()
