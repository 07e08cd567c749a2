"""The backend's loop on a quiet and on a hogged machine (issue 24), behind ``make bench``: a real backend
process walking (tripod, 0.1 m/s), first alone, then with one CPU-bound process per core beside it.

Prints and writes bench/loop_results.json: per phase the share of late ticks (ended more than one tick late,
from the backend's ``deadline_misses``), the simulated time per wall second, the state rate against the
configured one, and the simulated time the loop dropped. Goals: < 0.05 % late ticks quiet; <= 5 % late and
>= 0.95x real time hogged.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))  # the repo root: tests.procs

from backend.wire.client import RobotClient
from backend.wire.link import LinkOptions
from tests.procs import backend, free_port, wait_online

RESULTS = Path(__file__).with_name("loop_results.json")
RATE_HZ = 50.0
PHASE_S = 20.0
DT_S = 0.002


def _hog(stop_at: float) -> None:
    while time.monotonic() < stop_at:
        pass


def _phase(robot: RobotClient, seconds: float) -> dict:
    s0, n0, w0 = robot.state, robot.states_received, time.monotonic()
    while time.monotonic() - w0 < seconds:
        robot.drive(vx_mps=0.1)
        time.sleep(0.1)
    s1, wall = robot.state, time.monotonic() - w0
    ticks = (s1["t_s"] - s0["t_s"]) / DT_S
    return {
        "late_ticks_share": round((s1["deadline_misses"] - s0["deadline_misses"]) / max(ticks, 1.0), 5),
        "sim_per_wall": round((s1["t_s"] - s0["t_s"]) / wall, 3),
        "state_rate_share": round((robot.states_received - n0) / wall / RATE_HZ, 3),
        "dropped_s": round(s1["dropped_s"] - s0["dropped_s"], 3),
    }


def main() -> None:
    port = free_port()
    link = LinkOptions(connect=(f"tcp/127.0.0.1:{port}",))
    results: dict = {"cores": os.cpu_count()}
    with backend(port, "--rate", str(RATE_HZ)) as proc, RobotClient(link, operator="op-bench") as robot:
        wait_online(robot, proc)
        robot.send("lease", action="acquire")
        robot.drive(vx_mps=0.1)
        time.sleep(3.0)  # walking
        results["quiet"] = _phase(robot, PHASE_S)
        context = multiprocessing.get_context("spawn")
        stop_at = time.monotonic() + PHASE_S + 5.0
        hogs = [context.Process(target=_hog, args=(stop_at,)) for _ in range(os.cpu_count() or 2)]
        for hog in hogs:
            hog.start()
        try:
            time.sleep(2.0)
            results["hogged"] = _phase(robot, PHASE_S)
        finally:
            for hog in hogs:
                hog.terminate()
                hog.join()
        robot.drive()
    RESULTS.write_text(json.dumps(results, indent=1))
    print("| machine | late ticks | simulated / wall | state rate | dropped |")
    print("|---|---|---|---|---|")
    for phase in ("quiet", "hogged"):
        r = results[phase]
        print(
            f"| {phase} | {r['late_ticks_share']:.3%} | {r['sim_per_wall']:.2f}x | {r['state_rate_share']:.0%} "
            f"| {r['dropped_s']:.2f} s |"
        )


if __name__ == "__main__":
    main()
