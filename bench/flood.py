"""E-stops through a full-speed command flood (issue 26), behind ``make bench``: a real backend process, a
flooding client in a process of its own, and an operator who e-stops 20 times, all on loopback.

Prints and writes bench/flood_results.json: the flooder's rate, each e-stop's time from ``put`` to the first
state that shows it, the state rate against the configured one, the intake's drop counters and the refusal
events per second. Goals: 20 of 20 e-stops within 50 ms, state rate >= 90 %, refusal events < 10/s per sender.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))  # the repo root: tests.procs and tests.flooder

from backend.wire.client import RobotClient
from backend.wire.link import LinkOptions
from tests.procs import free_port, running, wait_online

RESULTS = Path(__file__).with_name("flood_results.json")
RATE_HZ = 50.0
FLOOD_S = 10.0
ESTOPS = 20


def run(flood: bool, tree: str | None = None) -> dict:
    """One trial; ``tree``: run the backend of another checkout (a baseline such as main), else this one's."""
    port = free_port()
    link = LinkOptions(connect=(f"tcp/127.0.0.1:{port}",))
    args = ["backend", "--robot-id", "hexapod", "--listen", f"tcp/127.0.0.1:{port}", "--rate", str(RATE_HZ)]
    with (
        running(args, cwd=tree) as proc,
        RobotClient(link, operator="op-stop", events_kept=5000) as robot,
    ):
        wait_online(robot, proc)
        robot.send("lease", action="acquire")
        robot.wait_for(lambda c: c.state["lease_holder"] == "op-stop", 5.0)
        command = [sys.executable, "-m", "tests.flooder", str(port), str(FLOOD_S), "flood"]
        flooder = subprocess.Popen(command, stdout=subprocess.PIPE, text=True) if flood else None
        time.sleep(2.0)
        since, n0, t0 = robot.events_received, robot.states_received, time.monotonic()
        latencies = []
        for _ in range(ESTOPS):
            robot.wait_for(lambda c: not c.state["estop"], 5.0)
            sent_s = time.monotonic()
            robot.send("estop")
            latencies.append(time.monotonic() - sent_s if robot.wait_for(lambda c: c.state["estop"], 2.0) else None)
            robot.send("reset")
            time.sleep(0.1)
        elapsed = time.monotonic() - t0
        events = robot.events_after(since)
        result = {
            "backend": tree or "this tree",
            "flood": flood,
            "estop_ms": [None if x is None else round(x * 1000, 1) for x in latencies],
            "estops_within_50_ms": sum(x is not None and x < 0.05 for x in latencies),
            "state_rate_share": round((robot.states_received - n0) / elapsed / RATE_HZ, 3),
            "rtf": robot.state["rtf"],
            "intake": robot.state["intake"],
            "flooder_refusal_events_per_s": round(
                sum(e["kind"] == "refused" and e.get("operator") == "flood" for e in events) / elapsed, 2
            ),
            "drop_reports_per_s": round(sum(e["kind"] == "dropped" for e in events) / elapsed, 2),
            "load_average_1min": round(os.getloadavg()[0], 1),  # the machine is shared: read figures against it
        }
        if flooder is not None:
            result["flooder"] = flooder.communicate(timeout=FLOOD_S + 20.0)[0].strip()
    return result


def main() -> None:
    """``python bench/flood.py [RUNS [BASELINE_TREE]]``: one run without a flood, then RUNS (default 3) with
    one; with a baseline checkout (e.g. /work/main), each flooded run of this tree follows one of the baseline
    (same minutes, same load)."""
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    baseline = sys.argv[2] if len(sys.argv) > 2 else None
    results = [run(False)]
    for _ in range(runs):
        if baseline is not None:
            results.append(run(True, baseline))
        results.append(run(True))
    RESULTS.write_text(json.dumps(results, indent=1))
    print("| backend | flood | e-stops <= 50 ms | median / max [ms] | state rate | rtf | rate-limited | refusal ev/s "
          "| load |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        ms = sorted(x if x is not None else float("inf") for x in r["estop_ms"])
        print(
            f"| {r['backend']} | {r.get('flooder', 'none')} | {r['estops_within_50_ms']}/{ESTOPS} "
            f"| {ms[len(ms) // 2]} / {ms[-1]} "
            f"| {r['state_rate_share']:.0%} | {r['rtf']} | {r['intake']['rate_limited']} "
            f"| {r['flooder_refusal_events_per_s']} | {r['load_average_1min']} |"
        )


if __name__ == "__main__":
    main()
