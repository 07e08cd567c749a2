"""Tick wall time where steps are planned: planning inside the tick vs plan-ahead in a worker process.

Two cases, each run twice in the same process (same machine load):

Wall time (``*_us``) and the tick thread's CPU time (``*_cpu_us``: what the tick itself costs, without
the time other processes on a loaded machine take from it).

* ``bricks``: bricks.laz in auto from its documented start (touch-down sensing, a map), the ticks
  that cross a step boundary (a new step index, a touch-down re-plan or a held stance);
* ``carry-two``: take up the 15 kg box, walk; the ticks that start a carry step (COG shifts).

Modes: ``in-tick`` (``SyncRunner()``: the plan computed within the tick that needs it, as before
plan-ahead) and ``process`` (``ProcessRunner()``: the backend's planner process). The loop is not paced
to wall time (it runs as fast as it can, slower than real time here), so a worker has more wall time per
step than in the real-time backend; late plans are counted. Writes bench/plan_ahead.json.

    python bench/plan_ahead.py [--seconds 20] [--case bricks carry-two] [--mode in-tick process]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _figures(us: list[float]) -> dict[str, float]:
    a = np.asarray(us) if us else np.zeros(1)
    return {"n": len(us), "median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _run(case: str, mode: str, seconds: float) -> dict[str, Any]:
    from backend.control.carry import CarryConfig
    from backend.control.controller import Command, Controller
    from backend.control.gaits import Gait
    from backend.control.plan_worker import ProcessRunner, SyncRunner
    from backend.scenarios.carry import held_object
    from backend.scenarios.terrain_walk import set_up_on_terrain
    from backend.world.sim import SimRobot
    from robot_model import REFERENCE

    runner = ProcessRunner() if mode == "process" else SyncRunner()
    if isinstance(runner, ProcessRunner) and not runner.wait_ready():
        raise RuntimeError("the planner process did not start")
    if case == "bricks":
        setup = set_up_on_terrain(REFERENCE, ROOT / "static" / "terrains" / "bricks.laz", runner=runner)
        sim, controller, frame = setup.sim, setup.controller, setup.frame

        def command(t: float) -> Command:
            return Command(0.08, auto_gait=True)
    else:
        config = CarryConfig()
        sim = SimRobot(REFERENCE, held=held_object(Gait.CARRY_TWO, config))
        controller = Controller(REFERENCE, carry_config=config, planner_runner=runner)
        frame = sim.read()
        controller.reset(frame)

        def command(t: float) -> Command:
            return Command() if t < 1.0 else Command(0.05, gait=Gait.CARRY_TWO)

    boundary: list[float] = []
    every: list[float] = []
    cpu: list[float] = []
    boundary_cpu: list[float] = []
    late = 0
    last_index = -1
    try:
        for _ in range(round(seconds / controller.control_dt_s)):
            t0, c0 = time.perf_counter(), time.thread_time()
            actuators, tel = controller.step(frame, command(frame.time_s))
            dt_us = (time.perf_counter() - t0) * 1e6
            cpu.append((time.thread_time() - c0) * 1e6)
            frame = sim.step(actuators)
            every.append(dt_us)
            replanned = tel.step_index != last_index or any(e.kind in ("touchdown", "plan") for e in tel.events)
            if replanned:
                boundary.append(dt_us)
                boundary_cpu.append(cpu[-1])
            late += sum(e.kind == "plan" for e in tel.events)
            last_index = tel.step_index
    finally:
        controller.close()
    return {
        "case": case,
        "mode": mode,
        "sim_s": seconds,
        "boundary_tick_us": _figures(boundary[1:]),
        "tick_us": _figures(every[10:]),
        "boundary_tick_cpu_us": _figures(boundary_cpu[1:]),
        "tick_cpu_us": _figures(cpu[10:]),
        "late_plans": late,
        "body_xy_m": [float(v) for v in frame.body_pos_w_m[:2]],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--case", nargs="+", default=["bricks", "carry-two"], choices=["bricks", "carry-two"])
    parser.add_argument("--mode", nargs="+", default=["in-tick", "process"], choices=["in-tick", "process"])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "plan_ahead.json")
    args = parser.parse_args(argv)
    runs = []
    for case in args.case:
        for mode in args.mode:
            run = _run(case, mode, args.seconds)
            runs.append(run)
            parts = [f"{case:9s} {mode:8s}"]
            for key in ("boundary_tick_us", "tick_us", "boundary_tick_cpu_us", "tick_cpu_us"):
                f = run[key]
                parts.append(f"{key} n={f['n']} median {f['median']:.0f} p99 {f['p99']:.0f} max {f['max']:.0f}")
            parts.append(f"late plans {run['late_plans']}; body at {run['body_xy_m']}")
            print("; ".join(parts), flush=True)
    args.out.write_text(json.dumps(runs, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
