"""Scenario ``walk``: walk on flat ground with a constant command, optionally switching gaits."""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.control.controller import Command, Controller
from backend.control.gaits import PHASE_TABLES, Gait
from backend.recording.scenario import scenario_recording
from backend.recording.tap import NO_RECORDING, Tap
from backend.scenarios.common import has_fallen
from backend.world.sim import SimRobot
from robot_model.geometry import LEG_NAMES, N_LEGS, RobotGeometry

LOG_EVERY_TICKS = 5  # CSV rows every 10 ms


@dataclass(frozen=True, kw_only=True)
class WalkSpec:
    gait: Gait = Gait.TRIPOD
    vx_mps: float = 0.15
    vy_mps: float = 0.0
    yaw_rate_rad_s: float = 0.0
    duration_s: float = 20.0
    switches: tuple[tuple[float, Gait], ...] = ()  # (time [s], gait) changes during the walk


@dataclass
class WalkLog:
    """Per-tick records of a walk (what the summary, CSV and gait diagram are made of)."""

    time_s: list[float] = field(default_factory=list)
    pose: list[np.ndarray] = field(default_factory=list)  # x, y, z, roll, pitch, yaw
    contact: list[tuple[bool, ...]] = field(default_factory=list)
    step_index: list[int] = field(default_factory=list)
    gait: list[Gait] = field(default_factory=list)
    swing_steps: set[int] = field(default_factory=set)


def _measured_duty(log: WalkLog) -> list[float] | None:
    """Contact fraction per leg over whole gait cycles of the final gait (the first cycle skipped)."""
    steps = np.array(log.step_index)
    final_gait = log.gait[-1]
    n = PHASE_TABLES[final_gait].n_steps
    walking = sorted(s for s in log.swing_steps if log.gait[int(np.argmax(steps == s))] == final_gait)
    if len(walking) < 2 * n + 1:
        return None
    first, last_complete = walking[n], walking[-1]  # the last step may be cut short by the end of the run
    count = (last_complete - first) // n * n
    if count < n:
        return None
    window = (steps >= first) & (steps < first + count)
    return np.array(log.contact)[window].mean(axis=0).tolist()


def _unwrap_yaw(log: WalkLog) -> np.ndarray:
    return np.unwrap(np.array([p[5] for p in log.pose]))


def run_walk(geom: RobotGeometry, spec: WalkSpec, recording: Tap = NO_RECORDING) -> tuple[dict[str, Any], WalkLog]:
    """Walk and return (summary, log)."""
    if not (math.isfinite(spec.duration_s) and spec.duration_s > 0.0):
        raise ValueError(f"duration must be a positive number of seconds, got {spec.duration_s!r}")
    sim = SimRobot(geom)
    controller = Controller(geom, control_dt_s=sim.config.control_dt_s)
    frame = sim.read()
    controller.reset(frame)
    recorded = scenario_recording(recording, "walk", sim, controller)  # --record
    start_xy, log, events = frame.body_pos_w_m[:2].copy(), WalkLog(), []
    switches = sorted(spec.switches, key=lambda s: s[0])
    gait = spec.gait
    fell, max_track, max_jump, saturated = False, 0.0, 0.0, 0
    prev_q = None
    wall_start = time.perf_counter()
    for _ in range(round(spec.duration_s / sim.config.control_dt_s)):
        while switches and frame.time_s >= switches[0][0]:
            gait = switches.pop(0)[1]
        command = Command(spec.vx_mps, spec.vy_mps, spec.yaw_rate_rad_s, gait)
        actuators, tel = controller.step(frame, command)
        frame = sim.step(actuators)
        if recorded is not None:
            recorded.tick(command, tel, frame)
        fell = fell or has_fallen(frame, geom)
        max_track = max(max_track, float(np.abs(tel.tracking_error_m).max()))
        if prev_q is not None:
            max_jump = max(max_jump, float(np.abs(tel.q_ref_m - prev_q).max()))
        prev_q = tel.q_ref_m
        saturated = max(saturated, tel.servo_saturated)
        events += [{"t_s": e.time_s, "kind": e.kind, "message": e.message} for e in tel.events]
        log.time_s.append(frame.time_s)
        log.pose.append(np.concatenate([frame.body_pos_w_m, tel.body_rpy_rad]))
        log.contact.append(tel.contact)
        log.step_index.append(tel.step_index)
        log.gait.append(tel.gait)
        if any(p.value == "swing" for p in tel.leg_phase):
            log.swing_steps.add(tel.step_index)
    wall_s = time.perf_counter() - wall_start
    return _summary(spec, log, start_xy, fell, max_track, max_jump, saturated, events, wall_s, controller), log


def _summary(
    spec: WalkSpec,
    log: WalkLog,
    start_xy: np.ndarray,
    fell: bool,
    max_track: float,
    max_jump: float,
    saturated: int,
    events: list[dict[str, Any]],
    wall_s: float,
    controller: Controller,
) -> dict[str, Any]:
    xy = np.array([p[:2] for p in log.pose])
    delta = xy[-1] - start_xy
    yaw = _unwrap_yaw(log)
    direction = np.array([spec.vx_mps, spec.vy_mps])
    if np.linalg.norm(direction) > 0.0:  # drift: across the commanded direction, in the start frame
        u = direction / np.linalg.norm(direction)
        c, s = math.cos(yaw[0]), math.sin(yaw[0])
        along_u = np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])
        lateral = float(abs(delta[0] * along_u[1] - delta[1] * along_u[0]))
    else:
        lateral = float(np.linalg.norm(delta))
    t = np.array(log.time_s)
    half = t >= t[-1] / 2
    yaw_rate = float(np.polyfit(t[half], yaw[half], 1)[0]) if half.sum() > 2 else 0.0
    distance = float(np.linalg.norm(delta))
    return {
        "scenario": "walk",
        "gait": spec.gait.value,
        "gait_final": log.gait[-1].value,
        "command": {"vx_mps": spec.vx_mps, "vy_mps": spec.vy_mps, "yaw_rate_rad_s": spec.yaw_rate_rad_s},
        "duration_s": float(t[-1]),
        "fell": fell,
        "distance_m": distance,
        "mean_speed_mps": distance / float(t[-1]),
        "lateral_drift_m": lateral,
        "heading_error_rad": float(yaw[-1] - (yaw[0] + _planned_yaw_change(controller, yaw[0]))),
        "yaw_total_rad": float(yaw[-1] - yaw[0]),
        "yaw_rate_measured_rad_s": yaw_rate,
        "duty_factor_measured": _measured_duty(log),
        "duty_factor_planned": PHASE_TABLES[log.gait[-1]].duty_factor,
        "max_tracking_error_m": max_track,
        "max_setpoint_jump_m": max_jump,
        "max_saturated_actuators": saturated,
        "events": events,
        "sim_rtf": float(t[-1]) / wall_s,
    }


def _planned_yaw_change(controller: Controller, yaw_start: float) -> float:
    """How far the planner has turned the body since the start (its own integration of the command)."""
    plan = controller.plan
    return float(np.unwrap([yaw_start, plan.body_yaw_rad])[1] - yaw_start)


def write_walk_outputs(out_dir: str | Path, log: WalkLog) -> tuple[Path, Path]:
    """DIR/walk.csv (body pose and foot contacts every 10 ms) and DIR/gait.png (contact timeline)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "walk.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["t_s", "x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad", "gait"]
            + [f"contact_{i + 1}" for i in range(N_LEGS)]
        )
        for k in range(0, len(log.time_s), LOG_EVERY_TICKS):
            writer.writerow(
                [
                    f"{log.time_s[k]:.3f}",
                    *(f"{v:.5f}" for v in log.pose[k]),
                    log.gait[k].value,
                    *(int(c) for c in log.contact[k]),
                ]
            )
    png_path = out / "gait.png"
    plot_gait_diagram(log, png_path)
    return csv_path, png_path


def plot_gait_diagram(log: WalkLog, path: Path) -> None:
    """Contact timeline per leg, legs 1..6 top to bottom: a bar where the foot is on the ground."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array(log.time_s)
    contact = np.array(log.contact)
    fig, ax = plt.subplots(figsize=(10, 3.2), dpi=100)
    for leg in range(N_LEGS):
        on = contact[:, leg]
        edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
        spans = [(t[a], t[min(b, len(t) - 1)] - t[a]) for a, b in zip(edges[::2], edges[1::2], strict=True)]
        ax.broken_barh(spans, (N_LEGS - leg - 0.4, 0.8), color="tab:blue")
    ax.set_yticks(range(N_LEGS, 0, -1), [f"{i + 1} {LEG_NAMES[i]}" for i in range(N_LEGS)])
    ax.set_xlabel("time [s]")
    ax.set_title("foot contact (bars: on the ground)")
    ax.set_xlim(t[0], t[-1])
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
