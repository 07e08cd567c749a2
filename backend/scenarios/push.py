"""Scenarios ``push-recovery`` (paper section 5.2) and ``push-limit``.

Pushes are sideways (+y, to the robot's left), away from foot 3 (middle
right), at the top of the body, while the tripod 1-3-5 supports and 2-4-6
swing: foot 3 unloads and the edge through feet 1 and 5 becomes the tipping
axis. Each push fires at the first tick at or after its nominal time at which
the swinging tripod is between 25 % and 35 % of its swing, so that every push
meets the same support.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.control.adaptation import AdaptationConfig
from backend.control.command import PUSH_MAX_FORCE_N
from backend.control.controller import Command, Controller
from backend.control.gaits import Gait, LegPhase
from backend.frames import PushRequest
from backend.recording.scenario import scenario_recording
from backend.recording.tap import NO_RECORDING, Tap
from backend.scenarios.common import has_fallen
from backend.world.sim import SimRobot
from robot_model.geometry import RobotGeometry

PUSH_POINT_BODY_M = (0.0, 0.0, 0.09)  # top centre of the body
PUSH_DIRECTION_W = np.array([0.0, 1.0, 0.0])  # to the left: away from foot 3
PUSH_DURATION_S = 0.3
RECOVERY_MARGIN = 0.3
WINDOW_S = 2.0  # statistics of a push: from its start to 2 s later
FOOT3 = 2  # leg 3's index
SWING_WINDOW = (0.25, 0.35)


@dataclass(frozen=True, kw_only=True)
class PushSpec:
    forces_n: tuple[float, ...] = (250.0, 400.0, 750.0)
    times_s: tuple[float, ...] = (18.0, 27.0, 36.0)
    adapt: bool = False
    vx_mps: float = 0.12
    duration_s: float = 42.0
    push_duration_s: float = PUSH_DURATION_S

    def __post_init__(self) -> None:
        if len(self.forces_n) != len(self.times_s) or not self.forces_n:
            raise ValueError("give one force per push time")
        for f in self.forces_n:
            if not (math.isfinite(f) and 0.0 <= f <= PUSH_MAX_FORCE_N):
                raise ValueError(f"push force must be in [0, {PUSH_MAX_FORCE_N:.0f}] N, got {f}")
        if sorted(self.times_s) != list(self.times_s) or self.times_s[-1] >= self.duration_s:
            raise ValueError("push times must increase and fall inside the run")


@dataclass
class PushLog:
    time_s: list[float] = field(default_factory=list)
    foot3_force_n: list[float] = field(default_factory=list)
    foot3_stance: list[bool] = field(default_factory=list)
    margin: list[float] = field(default_factory=list)
    margin_predicted: list[float] = field(default_factory=list)
    roll_rad: list[float] = field(default_factory=list)
    acc_x_mps2: list[float] = field(default_factory=list)
    contacts: list[int] = field(default_factory=list)
    push_times_s: list[float] = field(default_factory=list)


def _ready_to_push(controller: Controller) -> bool:
    plan = controller.plan
    return (
        plan.phases[1] is LegPhase.SWING
        and plan.phases[FOOT3] is LegPhase.STANCE
        and (SWING_WINDOW[0] <= plan.step_fraction <= SWING_WINDOW[1])
    )


def run_pushes(geom: RobotGeometry, spec: PushSpec, recording: Tap = NO_RECORDING) -> tuple[dict[str, Any], PushLog]:
    """Walk in tripod and push at the given times; returns (summary, log). ``recording``: ``--record``'s."""
    sim = SimRobot(geom)
    controller = Controller(geom, adaptation_config=AdaptationConfig(enabled=spec.adapt))
    frame = sim.read()
    controller.reset(frame)
    recorded = scenario_recording(recording, "push-recovery", sim, controller)
    walk = Command(spec.vx_mps, gait=Gait.TRIPOD)
    pending = list(zip(spec.times_s, spec.forces_n, strict=True))
    log, events, fell = PushLog(), [], False
    wall_start = time.perf_counter()
    for _ in range(round(spec.duration_s / sim.config.control_dt_s)):
        command = walk
        if pending and controller.time_s >= pending[0][0] and _ready_to_push(controller):
            _, force = pending.pop(0)
            push = PushRequest(tuple(force * PUSH_DIRECTION_W), spec.push_duration_s, PUSH_POINT_BODY_M)
            command = Command(spec.vx_mps, gait=Gait.TRIPOD, push=push)
            log.push_times_s.append(controller.time_s)
        actuators, tel = controller.step(frame, command)
        frame = sim.step(actuators)
        if recorded is not None:
            recorded.tick(command, tel, frame)
        fell = fell or has_fallen(frame, geom)
        st = tel.stability
        log.time_s.append(frame.time_s)
        log.foot3_force_n.append(float(st.force_filtered_n[FOOT3]))  # Kalman-filtered: the sensor reads ~8 N noise
        log.foot3_stance.append(tel.leg_phase[FOOT3] is LegPhase.STANCE)
        log.margin.append(st.margin)
        log.margin_predicted.append(st.margin_predicted)
        log.roll_rad.append(float(tel.body_rpy_rad[0]))
        log.acc_x_mps2.append(float(frame.imu_acc_mps2[0]))
        log.contacts.append(sum(st.contact))
        events += [{"t_s": e.time_s, "kind": e.kind, "message": e.message} for e in tel.events]
    threshold = controller.adapter.config.margin_threshold
    pushes = [
        _push_stats(log, t, f, threshold, spec.push_duration_s)
        for t, f in zip(log.push_times_s, spec.forces_n, strict=False)
    ]
    recovered = not fell and len(pushes) == len(spec.forces_n) and all(p["recovery_time_s"] is not None for p in pushes)
    summary = {
        "scenario": "push-recovery",
        "adapt": spec.adapt,
        "fell": fell,
        "recovered": recovered,
        "margin_threshold": threshold,
        "pushes": pushes,
        "events": events,
        "sim_rtf": float(log.time_s[-1]) / (time.perf_counter() - wall_start),
    }
    return summary, log


def _push_stats(log: PushLog, t_push: float, force: float, threshold: float, push_s: float) -> dict[str, Any]:
    t = np.array(log.time_s)
    window = (t >= t_push) & (t <= t_push + WINDOW_S)
    during = (t >= t_push) & (t <= t_push + push_s + 0.2)  # the push and the body's answer to it
    margin, predicted = np.array(log.margin)[window], np.array(log.margin_predicted)[window]
    tw = t[window]
    i_min = int(np.argmin(margin))
    crossed = np.flatnonzero(predicted < threshold)
    lead = float(tw[i_min] - tw[crossed[0]]) if crossed.size and crossed[0] <= i_min else None
    after = np.flatnonzero((margin > RECOVERY_MARGIN) & (tw > tw[i_min]))
    stance3 = np.array(log.foot3_stance)[during]
    foot3 = np.array(log.foot3_force_n)[during][stance3]
    return {
        "t_s": t_push,
        "force_n": force,
        "min_margin": float(margin.min()),
        "min_predicted_margin": float(predicted.min()),
        "foot3_min_force_n": float(foot3.min()) if foot3.size else None,
        "min_feet_in_contact": int(np.array(log.contacts)[during].min()),
        "lead_time_s": lead,
        "recovery_time_s": float(tw[after[0]] - t_push) if after.size else None,
    }


def plot_push_recovery(log: PushLog, path: Path, threshold: float) -> None:
    """The four panels of the paper's Fig. 16."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array(log.time_s)
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), dpi=100, sharex=True)
    axes[0].plot(t, log.foot3_force_n, lw=0.8)
    axes[0].set_ylabel("foot 3 Fz,\nfiltered [N]")
    axes[1].plot(t, log.margin, lw=0.8, label="measured")
    axes[1].plot(t, log.margin_predicted, lw=0.8, label="predicted")
    axes[1].axhline(threshold, color="tab:red", ls="--", lw=0.8, label="threshold")
    axes[1].set_ylabel("margin")
    axes[1].legend(loc="lower left", fontsize=8)
    axes[2].plot(t, np.rad2deg(log.roll_rad), lw=0.8)
    axes[2].set_ylabel("roll about\ntipping axis [deg]")
    axes[3].plot(t, log.acc_x_mps2, lw=0.8)
    axes[3].set_ylabel("body x acc [m/s^2]")
    axes[3].set_xlabel("time [s]")
    for ax in axes:
        for tp in log.push_times_s:
            ax.axvline(tp, color="0.6", lw=0.6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def survives_push(
    geom: RobotGeometry, force_n: float, adapt: bool, *, settle_s: float = 4.0, after_s: float = 4.0
) -> bool:
    """One tripod walk with one push at the first ready instant after ``settle_s``; True if it did not fall."""
    spec = PushSpec(forces_n=(force_n,), times_s=(settle_s,), adapt=adapt, duration_s=settle_s + 2.0 + after_s)
    summary, _ = run_pushes(geom, spec)
    return not summary["fell"]


def push_limit(
    geom: RobotGeometry, adapt: bool, *, low_n: float = 0.0, high_n: float = 3000.0, tolerance_n: float = 25.0
) -> dict[str, Any]:
    """Bisect the largest 0.3 s sideways push the tripod-walking robot survives."""
    if survives_push(geom, high_n, adapt):
        return {"scenario": "push-limit", "adapt": adapt, "max_survived_force_n": high_n, "bracket_n": [high_n, None]}
    trials = []
    while high_n - low_n > tolerance_n:
        mid = 0.5 * (low_n + high_n)
        ok = survives_push(geom, mid, adapt)
        trials.append({"force_n": mid, "survived": ok})
        low_n, high_n = (mid, high_n) if ok else (low_n, mid)
    return {
        "scenario": "push-limit",
        "adapt": adapt,
        "max_survived_force_n": low_n,
        "bracket_n": [low_n, high_n],
        "trials": trials,
    }
