"""Scenario ``rough-terrain`` (paper section 5.1): blind walking over bricks scattered on the floor.

The robot walks straight ahead (tripod by default, 2.5 s swings as in the
paper) with no map: the planner expects flat ground, and the compliance block
(foot impedances, touch-down sensing, posture) copes with what the feet meet.
The run ends when the body has covered ``distance_m`` or after a time limit.
``brick_step`` describes the first swing whose foot comes to rest on top of a
brick (the paper's Fig. 13): planned and actual end height, and when its z
stopped changing (stays within 1 mm up to 0.5 s after the swing).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.control.adaptation import AdaptationConfig
from backend.control.compliance import ComplianceConfig
from backend.control.controller import Command, Controller
from backend.control.gaits import PHASE_TABLES, Gait, GaitParams, LegPhase
from backend.control.posture import PostureConfig
from backend.recording.scenario import scenario_recording
from backend.recording.tap import NO_RECORDING, Tap
from backend.scenarios.common import has_fallen
from backend.world.sim import SimRobot
from backend.world.terrain import MAX_BRICK_HEIGHT_M, BrickField, ground_height_m, scatter_bricks
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.rotations import quat_to_mat

SETTLE_TOLERANCE_M = 0.001
AFTER_SWING_S = 0.5  # a settled foot stays within tolerance this long after its swing too
SPEED_FRACTION = 0.9  # walk at 90 % of the speed the stride limit allows
BRICK_COUNT = 24  # bricks of one height: ~11 % of the 3.7 m x 1.9 m strip
RUBBLE_COUNT = 70  # random rubble: ~30 % covered
# The paper's experiment walks the gait it is given: no margin-triggered adaptation by default. On rubble
# the adapter's trigger is a foot seating on a stone's edge and sliding off under load (a dip of the
# predicted margin for a few milliseconds); its reflexes (swings put down on unknown ground, 6 s of
# quadruped) cost more than they save: rubble seed 0 took 50.9 s with them and 26.8 s without, and with
# them on 20 mm bricks a foot left behind ran into its stroke end (docs/performance.md). ``--adapt``
# switches them on, without the push reflexes: no step "into the push" (a low margin here comes from where
# the feet landed, not from a push) and no lowered body (with feet on bricks a lower body runs the short
# legs into their stroke ends).
ROUGH_ADAPTATION = AdaptationConfig(step_out_m=0.0, body_lowering_m=0.0)
NO_ADAPTATION = AdaptationConfig(enabled=False)
STEP_CLEARANCE_M = 0.03  # swing apex above the tallest brick
HIGH_STEP_M = 0.08  # steps higher than this raise the body by the excess
TIME_ALLOWANCE = 3.0  # the run may take three times what the commanded speed needs (plus 20 s)
SUSTAINED_S = 0.01  # peak_foot_force_10ms_n: the largest force held (on average) this long


@dataclass(frozen=True, kw_only=True)
class RoughSpec:
    brick_height_m: float = 0.02
    rubble: bool = False  # random heights in [0, brick_height_m], random sizes, denser
    seed: int = 0
    compliance: bool = True
    gait: Gait = Gait.TRIPOD
    distance_m: float = 3.0
    step_period_s: float = 2.5
    brick_count: int | None = None  # None: BRICK_COUNT or RUBBLE_COUNT
    adaptation: AdaptationConfig = field(default_factory=lambda: NO_ADAPTATION)

    def __post_init__(self) -> None:
        h = self.brick_height_m
        if isinstance(h, bool) or not isinstance(h, int | float) or not (math.isfinite(h) and 0.0 < h):
            raise ValueError(f"brick height must be a positive number of metres, got {h!r}")
        if h > MAX_BRICK_HEIGHT_M:
            raise ValueError(f"brick height {h} m is beyond {MAX_BRICK_HEIGHT_M} m (no leg steps that high)")
        if not (math.isfinite(self.distance_m) and 0.0 < self.distance_m <= 20.0):
            raise ValueError(f"distance must be in (0, 20] m, got {self.distance_m}")
        GaitParams(step_period_s=self.step_period_s)  # validates the period

    @property
    def step_height_m(self) -> float:
        return min(max(0.06, self.brick_height_m + STEP_CLEARANCE_M), 0.15)

    @property
    def body_height_m(self) -> float:
        """Standing height, raised for tall steps: the legs reach only ~0.175 m up from a nominal foothold."""
        return min(0.82 + max(0.0, self.step_height_m - HIGH_STEP_M), 0.92)

    @property
    def params(self) -> GaitParams:
        return GaitParams(
            step_period_s=self.step_period_s, step_height_m=self.step_height_m, body_height_m=self.body_height_m
        )

    @property
    def speed_mps(self) -> float:
        stance_s = PHASE_TABLES[self.gait].stance_steps * self.step_period_s
        return SPEED_FRACTION * self.params.stride_limit_m / stance_s

    def bricks(self) -> BrickField:
        count = self.brick_count if self.brick_count is not None else (RUBBLE_COUNT if self.rubble else BRICK_COUNT)
        return BrickField(height_m=self.brick_height_m, rubble=self.rubble, count=count, seed=self.seed)


@dataclass
class SwingRecord:
    """One swing of one foot: time, planned and actual foot position (actual = simulator ground truth)."""

    leg: int
    t_start_s: float
    duration_s: float
    planned_end_z_m: float
    time_s: list[float] = field(default_factory=list)
    planned_w_m: list[np.ndarray] = field(default_factory=list)
    actual_w_m: list[np.ndarray] = field(default_factory=list)

    @property
    def done(self) -> bool:
        return bool(self.time_s) and self.time_s[-1] >= self.t_start_s + self.duration_s + AFTER_SWING_S - 1e-9

    def end_index(self) -> int:
        t = np.array(self.time_s)
        return int(np.searchsorted(t, self.t_start_s + self.duration_s - 1e-9))

    def settle_time_s(self) -> float:
        """Time into the swing after which z stays within 1 mm of its value at the swing's end."""
        z = np.array([p[2] for p in self.actual_w_m])
        t = np.array(self.time_s) - self.t_start_s
        z_end = z[min(self.end_index(), len(z) - 1)]
        outside = np.flatnonzero(np.abs(z - z_end) > SETTLE_TOLERANCE_M)
        return 0.0 if outside.size == 0 else float(t[min(outside[-1] + 1, len(t) - 1)])


def run_rough(
    geom: RobotGeometry, spec: RoughSpec, recording: Tap = NO_RECORDING
) -> tuple[dict[str, Any], SwingRecord | None]:
    """Walk blind over the spec's bricks; returns (summary, the brick step's record or None)."""
    bricks = scatter_bricks(spec.bricks())
    sim = SimRobot(geom, bricks=bricks)
    compliance = ComplianceConfig(enabled=spec.compliance)
    controller = Controller(
        geom,
        control_dt_s=sim.config.control_dt_s,
        compliance_config=compliance,
        posture_config=PostureConfig(enabled=spec.compliance),
        adaptation_config=spec.adaptation,
    )
    depth = compliance.landing_depth_m if spec.compliance else 0.0
    frame = sim.read()
    controller.reset(frame)
    recorded = scenario_recording(recording, "rough-terrain", sim, controller)  # --record
    command = Command(spec.speed_mps, gait=spec.gait, params=spec.params)
    start_xy = frame.body_pos_w_m[:2].copy()
    fell, max_tilt, peak_force, counts = False, 0.0, 0.0, {"early": 0, "late": 0}
    window = max(1, round(SUSTAINED_S / sim.config.control_dt_s))
    recent, peak_sustained = np.zeros((window, N_LEGS)), 0.0
    open_swings: dict[int, SwingRecord] = {}
    brick_step: SwingRecord | None = None
    phases = (LegPhase.STANCE,) * N_LEGS
    events: list[dict[str, Any]] = []
    max_ticks = round((TIME_ALLOWANCE * spec.distance_m / spec.speed_mps + 20.0) / sim.config.control_dt_s)
    wall_start = time.perf_counter()
    for _ in range(max_ticks):
        actuators, tel = controller.step(frame, command)
        frame = sim.step(actuators)
        if recorded is not None:
            recorded.tick(command, tel, frame)
        fell = fell or has_fallen(frame, geom)
        max_tilt = max(max_tilt, math.degrees(math.acos(min(1.0, quat_to_mat(frame.body_quat_wxyz)[2, 2]))))
        force = np.linalg.norm(frame.foot_force_w_n, axis=1)
        peak_force = max(peak_force, float(force.max()))
        recent = np.roll(recent, 1, axis=0)
        recent[0] = force
        peak_sustained = max(peak_sustained, float(recent.mean(axis=0).max()))
        for e in tel.events:
            counts[e.kind] = counts.get(e.kind, 0) + 1
            events.append({"t_s": e.time_s, "kind": e.kind, "message": e.message})
        feet = sim.foot_positions_w()
        for leg in range(N_LEGS):
            if tel.leg_phase[leg] is LegPhase.SWING and phases[leg] is LegPhase.STANCE and leg not in open_swings:
                plan = controller.planner.swing_plan(leg)
                if plan is not None:
                    t0, trajectory = plan
                    duration = float(getattr(trajectory, "duration_s", spec.step_period_s))
                    end_z = float(trajectory.end_w_m[2]) + depth  # the planned foothold (expected ground)
                    open_swings[leg] = SwingRecord(leg, t0, duration, end_z)
            record = open_swings.get(leg)
            if record is not None:
                tau = frame.time_s - record.t_start_s
                plan = controller.planner.swing_plan(leg)
                planned = record.planned_w_m[-1] if record.planned_w_m else feet[leg]
                if plan is not None and plan[0] == record.t_start_s:
                    planned = plan[1](tau)[0]
                record.time_s.append(frame.time_s)
                record.planned_w_m.append(np.array(planned, dtype=float))
                record.actual_w_m.append(feet[leg].copy())
                if record.done:
                    del open_swings[leg]
                    if brick_step is None and _on_brick(record, bricks, depth):
                        brick_step = record
        phases = tel.leg_phase
        if fell or np.linalg.norm(frame.body_pos_w_m[:2] - start_xy) >= spec.distance_m:
            break
    wall_s = time.perf_counter() - wall_start
    summary = {
        "scenario": "rough-terrain",
        "gait": spec.gait.value,
        "compliance": spec.compliance,
        "seed": spec.seed,
        "brick_height_m": spec.brick_height_m,
        "rubble": spec.rubble,
        "bricks": len(bricks),
        "speed_command_mps": spec.speed_mps,
        "step_period_s": spec.step_period_s,
        "step_height_m": spec.step_height_m,
        "body_height_m": spec.body_height_m,
        "duration_s": frame.time_s,
        "fell": fell,
        "distance_m": float(np.linalg.norm(frame.body_pos_w_m[:2] - start_xy)),
        "max_body_tilt_deg": max_tilt,
        "early_touchdowns": counts["early"],
        "late_touchdowns": counts["late"],
        "peak_foot_force_n": peak_force,
        "peak_foot_force_10ms_n": peak_sustained,
        "brick_step": None if brick_step is None else _brick_step_summary(brick_step),
        "events": events,
        "sim_rtf": frame.time_s / wall_s,
    }
    return summary, brick_step


def _on_brick(record: SwingRecord, bricks: tuple, depth: float) -> bool:
    """The swing ended with the foot resting on a brick's top (not caught on an edge)."""
    end = record.actual_w_m[record.end_index() if record.end_index() < len(record.actual_w_m) else -1]
    top = ground_height_m(bricks, end[:2])
    return top > 0.0 and end[2] - record.planned_end_z_m > 0.5 * top


def _brick_step_summary(record: SwingRecord) -> dict[str, Any]:
    end = record.actual_w_m[min(record.end_index(), len(record.actual_w_m) - 1)]
    return {
        "leg": record.leg + 1,
        "swing_start_s": record.t_start_s,
        "swing_duration_s": record.duration_s,
        "planned_end_z_m": record.planned_end_z_m,
        "actual_end_z_m": float(end[2]),
        "settle_time_s": record.settle_time_s(),
    }


def plot_brick_step(record: SwingRecord, path: Path) -> None:
    """x, y, z of the brick-stepping foot against time into its swing, planned and actual (paper Fig. 13)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array(record.time_s) - record.t_start_s
    planned, actual = np.array(record.planned_w_m), np.array(record.actual_w_m)
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), dpi=100, sharex=True)
    for k, (ax, name) in enumerate(zip(axes, ("x", "y", "z"), strict=True)):
        ax.plot(t, planned[:, k], "--", color="tab:gray", label="planned")
        ax.plot(t, actual[:, k], color="tab:red", label="actual")
        ax.axvline(record.duration_s, color="k", lw=0.5)
        ax.set_ylabel(f"{name} [m]")
    axes[0].legend(loc="best")
    axes[0].set_title(f"foot {record.leg + 1} stepping on a brick (swing {record.duration_s:.1f} s)")
    axes[-1].set_xlabel("time into the swing [s]")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
