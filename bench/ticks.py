"""The controller tick (``Controller.step`` wall time) in every gait and terrain case of issue 24, behind
``make bench`` (bench/run.py writes the ``tick_us`` object of bench/results.json from it).

Cases: the walking gaits on flat ground (tripod, quadruped, one-by-one), 20 mm bricks (rough, compliance
on), bricks.laz in ``auto`` on its map across step boundaries (mapped walk), the stairs scenario's staircase
and carrying with two legs (take-up and walk). Steps are planned as in the backend: ahead, in a planner
process (``ProcessRunner``, started and ready before the case), with the loop paced to wall time so the
planner has the real time a step gives it (the tick never plans; a plan late at a boundary holds the
stance and is counted). Each: ``warmup_s`` of simulated time, then ``measure_s``
timed; per case the median, p99 and max of the tick [us] in wall time, the same in the thread's CPU time
(``cpu_*``: what the tick costs without the time the scheduler gave other processes, which dominates
wall-time p99 and max on a loaded machine), and the full stack's real-time factor over the bare physics'
(controller tick + ``SimRobot.step`` against ``SimRobot.step`` alone: its physics steps and its sensor
read-out) in the same run. Every figure also as a ratio to one numpy ufunc call on six elements,
measured in the same process (these machines are noisy).

``python bench/ticks.py [case ...]`` runs cases alone and prints their table.
"""

from __future__ import annotations

import statistics
import sys
import time
import timeit
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.control.carry import CarryConfig
from backend.control.compliance import ComplianceConfig
from backend.control.controller import Command, Controller
from backend.control.gaits import Gait
from backend.control.plan_worker import ProcessRunner, Runner
from backend.control.posture import PostureConfig
from backend.frames import SensorFrame
from backend.scenarios.carry import SETTLE_S, held_object
from backend.scenarios.rough import RoughSpec
from backend.scenarios.stairs import STAIRS_ADAPTATION, StairsSpec, stairs_profile
from backend.scenarios.terrain_walk import set_up_on_terrain
from backend.world.sim import SimRobot
from backend.world.terrain import scatter_bricks
from robot_model import REFERENCE

TERRAINS = Path(__file__).resolve().parents[1] / "static" / "terrains"
WALK_SPEED_MPS = {Gait.TRIPOD: 0.17, Gait.QUADRUPED: 0.10, Gait.ONE_BY_ONE: 0.05}
CARRY_SPEED_MPS = 0.05

# a command per simulated time [s]
Commands = Callable[[float, Controller], Command]


@dataclass(frozen=True)
class Case:
    """A benchmark case: how to set up the stack, what to command, how long to warm up and measure."""

    name: str
    set_up: Callable[[Runner], tuple[SimRobot, Controller, SensorFrame]]
    command: Commands
    warmup_s: float = 2.0
    measure_s: float = 6.0


def _reset(sim: SimRobot, controller: Controller) -> tuple[SimRobot, Controller, SensorFrame]:
    frame = sim.read()
    controller.reset(frame)
    return sim, controller, frame


def _flat(gait: Gait) -> Case:
    def set_up(runner: Runner) -> tuple[SimRobot, Controller, SensorFrame]:
        sim = SimRobot(REFERENCE)
        return _reset(sim, Controller(REFERENCE, planner_runner=runner))

    command = Command(WALK_SPEED_MPS[gait], gait=gait)
    return Case(f"flat {gait.value}", set_up, lambda t, c: command)


def _rough() -> Case:
    spec = RoughSpec(brick_height_m=0.02, seed=0)

    def set_up(runner: Runner) -> tuple[SimRobot, Controller, SensorFrame]:
        sim = SimRobot(REFERENCE, bricks=scatter_bricks(spec.bricks()))
        controller = Controller(
            REFERENCE, compliance_config=ComplianceConfig(), posture_config=PostureConfig(), planner_runner=runner
        )
        return _reset(sim, controller)

    command = Command(spec.speed_mps, gait=spec.gait, params=spec.params)
    return Case("rough 20 mm bricks", set_up, lambda t, c: command)


def _mapped() -> Case:
    def set_up(runner: Runner) -> tuple[SimRobot, Controller, SensorFrame]:
        setup = set_up_on_terrain(REFERENCE, TERRAINS / "bricks.laz", runner=runner)
        return setup.sim, setup.controller, setup.frame

    command = Command(0.08, auto_gait=True)
    return Case("bricks.laz auto (mapped)", set_up, lambda t, c: command, measure_s=30.0)


def _stairs() -> Case:
    spec = StairsSpec()

    def set_up(runner: Runner) -> tuple[SimRobot, Controller, SensorFrame]:
        sim = SimRobot(REFERENCE, bricks=spec.staircase.slabs())
        controller = Controller(
            REFERENCE,
            control_dt_s=sim.config.control_dt_s,
            adaptation_config=STAIRS_ADAPTATION,
            planner_runner=runner,
        )
        frame = sim.read()
        controller.reset(frame)
        controller.set_stairs(stairs_profile(spec), spec.stairs_config)
        return sim, controller, frame

    command = Command(spec.speed_mps, gait=Gait.STAIRS, params=spec.params)
    return Case("stairs", set_up, lambda t, c: command, measure_s=20.0)


def _carry_two() -> Case:
    config = CarryConfig()

    def set_up(runner: Runner) -> tuple[SimRobot, Controller, SensorFrame]:
        sim = SimRobot(REFERENCE, held=held_object(Gait.CARRY_TWO, config))
        controller = Controller(
            REFERENCE, control_dt_s=sim.config.control_dt_s, carry_config=config, planner_runner=runner
        )
        return _reset(sim, controller)

    def command(t: float, controller: Controller) -> Command:
        if t < SETTLE_S:
            return Command()
        if not controller.planner.carry.held_legs:
            return Command(gait=Gait.CARRY_TWO)  # the take-up: COG shift, then the lift
        return Command(CARRY_SPEED_MPS, gait=Gait.CARRY_TWO)

    return Case("carry-two", set_up, command, warmup_s=0.0, measure_s=20.0)


CASES = {
    "flat_tripod": _flat(Gait.TRIPOD),
    "flat_quadruped": _flat(Gait.QUADRUPED),
    "flat_one_by_one": _flat(Gait.ONE_BY_ONE),
    "rough": _rough(),
    "mapped_walk": _mapped(),
    "stairs": _stairs(),
    "carry_two": _carry_two(),
}


def ufunc_us() -> float:
    """The baseline: one numpy ufunc call on six elements [us] (median of 7 repeats)."""
    a, b = np.random.default_rng(0).random((2, 6))
    return statistics.median(timeit.repeat(lambda: a * b, number=200_000, repeat=7)) / 200_000 * 1e6


def run_case(case: Case) -> dict:
    """Warm up, then time every tick and every physics step of ``measure_s``, paced to wall time."""
    runner = ProcessRunner()
    if not runner.wait_ready():
        raise RuntimeError("the planner process did not start")
    sim, controller, frame = case.set_up(runner)
    try:
        return _timed(case, sim, controller, frame)
    finally:
        controller.close()


def _timed(case: Case, sim: SimRobot, controller: Controller, frame: SensorFrame) -> dict:
    dt = sim.config.control_dt_s
    start = time.perf_counter()
    for k in range(round(case.warmup_s / dt)):
        actuators, _ = controller.step(frame, case.command(frame.time_s, controller))
        frame = sim.step(actuators)
        _pace(start, k, dt)
    n = round(case.measure_s / dt)
    ticks, cpu, physics, boundary = np.empty(n), np.empty(n), np.empty(n), []
    index, late, start = None, 0, time.perf_counter()
    for k in range(n):
        command = case.command(frame.time_s, controller)
        c0 = time.thread_time()
        t0 = time.perf_counter()
        actuators, tel = controller.step(frame, command)
        t1 = time.perf_counter()
        c1 = time.thread_time()
        frame = sim.step(actuators)
        ticks[k], cpu[k], physics[k] = t1 - t0, c1 - c0, time.perf_counter() - t1
        if index is not None and tel.step_index != index:  # this tick adopted the next step's plan
            boundary.append(ticks[k])
        index = tel.step_index
        late += sum(e.kind == "plan" for e in tel.events)
        _pace(start, k, dt)
    ticks_us, cpu_us, boundary_us = ticks * 1e6, cpu * 1e6, np.array(boundary) * 1e6
    full_rtf, bare_rtf = case.measure_s / (ticks.sum() + physics.sum()), case.measure_s / physics.sum()
    return {
        "median": float(np.median(ticks_us)),
        "p99": float(np.percentile(ticks_us, 99)),
        "max": float(ticks_us.max()),
        "ratio_full_to_bare": full_rtf / bare_rtf,
        "cpu_median": float(np.median(cpu_us)),
        "cpu_p99": float(np.percentile(cpu_us, 99)),
        "cpu_max": float(cpu_us.max()),
        "physics_median": float(np.median(physics) * 1e6),
        "full_stack_rtf": full_rtf,
        "bare_physics_rtf": bare_rtf,
        "step_boundary_ticks": len(boundary_us),
        "step_boundary_median": float(np.median(boundary_us)) if len(boundary_us) else None,
        "step_boundary_max": float(boundary_us.max()) if len(boundary_us) else None,
        "late_plan_events": late,
    }


def _pace(start: float, k: int, dt: float) -> None:
    """Sleep until tick ``k + 1`` is due in wall time (as the backend's pacer does)."""
    wait = start + (k + 1) * dt - time.perf_counter()
    if wait > 0.0:
        time.sleep(wait)


def tick_figures(names: list[str] | None = None) -> dict:
    """``tick_us`` of bench/results.json: per case its figures [us], and the baseline."""
    unit = ufunc_us()
    figures: dict = {"baseline_numpy_ufunc_6_elements_us": unit}
    for name in names or list(CASES):
        entry = run_case(CASES[name])
        entry["median_to_ufunc"] = entry["median"] / unit
        figures[name] = entry
    return figures


def tick_markdown(figures: dict) -> str:
    """The ``tick_us`` figures as a Markdown table."""
    unit = figures["baseline_numpy_ufunc_6_elements_us"]
    lines = [
        "| case | tick median | p99 | max | CPU median / p99 / max | median / ufunc | full / bare RTF "
        "| step-boundary ticks: max |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, entry in figures.items():
        if not isinstance(entry, dict):
            continue
        boundary = "-" if entry["step_boundary_max"] is None else f"{entry['step_boundary_max']:.0f} us"
        lines.append(
            f"| {CASES[name].name} | {entry['median']:.0f} us | {entry['p99']:.0f} us | {entry['max']:.0f} us | "
            f"{entry['cpu_median']:.0f} / {entry['cpu_p99']:.0f} / {entry['cpu_max']:.0f} us | "
            f"{entry['median'] / unit:.0f}x | {entry['ratio_full_to_bare']:.2f} | {boundary} |"
        )
    lines.append(f"| baseline: numpy ufunc, 6 elements | {unit:.2f} us | | | | 1 | | |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(tick_markdown(tick_figures(sys.argv[1:] or None)))
