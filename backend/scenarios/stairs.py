"""Scenario ``stairs`` (paper 4.1.1): climb a staircase of boxes with the climbing-stairs gait, cross the
landing and climb down the other side.

The staircase (``backend.world.staircase``) stands in the MuJoCo world; the
controller knows it from the map (an elevation map of the world, read by
``perception.stairs``: count, rise, run and where the risers are), or, with
``use_map=False``, from the given dimensions. The plan is trusted (no
compliance): the paper's stairs experiment, too, ran on preset stair data.

Measured (ground truth, not the plan): ``steps_climbed_up`` is the highest
tread on which all six feet stood at once (``steps`` = all on the landing),
``steps_climbed_down`` how many treads below the landing all six feet stood
afterwards (``steps`` = all back on the floor beyond the stairs); a foot
stands on a tread when its sphere rests within ``REST_TOLERANCE_M`` of that
tread's top. ``min_edge_distance_m``: the closest a resting foot came to a
riser line (a foot on a nosing would show ~0). ``min_margin`` is the stability
observer's eq (25) margin over the run (after its warm-up); ``min_cog_margin_m``
the ground truth beside it: the closest the COG's projection came to an edge of
the polygon of the loaded feet (quasi-static, negative outside).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.control.adaptation import AdaptationConfig
from backend.control.controller import OBSERVER_WARMUP_S, Command, Controller
from backend.control.gaits import DEFAULT_PARAMS, PHASE_TABLES, Gait, GaitParams
from backend.control.stability import convex_hull, edge_distances
from backend.control.stairs import (
    STAIRS_CLEARANCE_M,
    STAIRS_STEP_PERIOD_S,
    StairProfile,
    StairsConfig,
    body_height_for_rise_m,
    profile_from_map,
)
from backend.recording.scenario import scenario_recording
from backend.recording.tap import NO_RECORDING, Tap
from backend.scenarios.common import has_fallen
from backend.world.sim import SimRobot
from backend.world.staircase import FOOT_SPAN_M, StaircaseSpec
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.rotations import quat_to_rpy

REST_TOLERANCE_M = 0.015  # a foot-sphere bottom this close to a tread top rests on it
END_MARGIN_M = 0.3  # the run ends with the rear feet this far past the last riser
TIME_ALLOWANCE = 1.6  # the run may take this much longer than the commanded speed needs (plus 20 s)
RECORD_PERIOD_S = 0.05
LOADED_FOOT_N = 20.0  # ground truth support: a foot pushing down at least this hard
# No margin reflexes: an interrupted swing lands on the planner's flat ground, not on a tread. The
# observer still measures the margin throughout.
STAIRS_ADAPTATION = AdaptationConfig(enabled=False)


@dataclass(frozen=True, kw_only=True)
class StairsSpec:
    staircase: StaircaseSpec = field(default_factory=StaircaseSpec)
    use_map: bool = True  # stair dimensions from the map (perception), else as given
    step_period_s: float = STAIRS_STEP_PERIOD_S
    body_height_m: float | None = None  # None: body_height_for_rise_m of the staircase's rise
    clearance_m: float = STAIRS_CLEARANCE_M
    time_limit_s: float | None = None  # None: TIME_ALLOWANCE x what the commanded speed needs
    stairs_config: StairsConfig | None = None  # None: the stairs planning defaults

    def __post_init__(self) -> None:
        _ = self.params  # validates period, clearance and height against GaitParams' bounds

    @property
    def params(self) -> GaitParams:
        return GaitParams(
            step_period_s=self.step_period_s,
            step_height_m=self.clearance_m,
            body_height_m=self.body_height_m or body_height_for_rise_m(self.staircase.rise_m),
            stride_limit_m=DEFAULT_PARAMS[Gait.STAIRS].stride_limit_m,
        )

    @property
    def speed_mps(self) -> float:
        """One tread per gait cycle: the body advances a run per cycle (stride from the stair dimensions)."""
        return self.staircase.run_m / (PHASE_TABLES[Gait.STAIRS].n_steps * self.step_period_s)

    @property
    def distance_m(self) -> float:
        return self.staircase.end_x_m + 0.5 * FOOT_SPAN_M + END_MARGIN_M


def stairs_profile(spec: StairsSpec) -> StairProfile:
    """What the controller is told: the map's detected stairs, or the given dimensions."""
    if spec.use_map:
        return profile_from_map(spec.staircase.elevation_map(), (0.0, 0.0), 0.0)
    return spec.staircase.profile()


def resting_levels(feet_w_m: np.ndarray, spec: StaircaseSpec, foot_radius_m: float) -> np.ndarray:
    """Per foot: the tread index (0 floor .. steps landing) it rests on, or -1 when it is in the air."""
    truth = spec.height_at(feet_w_m[:, :2])
    resting = np.abs(feet_w_m[:, 2] - foot_radius_m - truth) < REST_TOLERANCE_M
    return np.where(resting, np.rint(truth / spec.rise_m).astype(int), -1)


def run_stairs(
    geom: RobotGeometry, spec: StairsSpec, recording: Tap = NO_RECORDING
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Climb up and (when the staircase has a way down) down; returns (summary, time series)."""
    stairs = spec.staircase
    sim = SimRobot(geom, bricks=stairs.slabs())
    controller = Controller(geom, control_dt_s=sim.config.control_dt_s, adaptation_config=STAIRS_ADAPTATION)
    frame = sim.read()
    controller.reset(frame)
    recorded = scenario_recording(recording, "stairs", sim, controller)  # --record
    profile = stairs_profile(spec)
    controller.set_stairs(profile, spec.stairs_config)
    command = Command(spec.speed_mps, gait=Gait.STAIRS, params=spec.params)
    r = geom.leg.foot_radius_m
    risers = np.array(stairs.riser_x_m)
    limit_s = spec.time_limit_s or TIME_ALLOWANCE * spec.distance_m / spec.speed_mps + 20.0
    fell, min_margin, max_tilt, up, down_low = False, math.inf, 0.0, 0, stairs.steps
    min_edge, on_stairs_seen, min_cog, min_margin_t_s = math.inf, False, math.inf, math.nan
    carry_refusal: str | None = None
    counts: dict[str, int] = {}
    events: list[dict[str, Any]] = []
    series: dict[str, list] = {"t_s": [], "body_z_m": [], "pitch_deg": [], "feet_z_m": [], "margin": []}
    next_record = 0.0
    wall_start = time.perf_counter()
    while frame.time_s < limit_s:
        actuators, tel = controller.step(frame, command)
        frame = sim.step(actuators)
        if recorded is not None:
            recorded.tick(command, tel, frame)
        fell = fell or has_fallen(frame, geom)
        rpy = quat_to_rpy(frame.body_quat_wxyz)
        max_tilt = max(max_tilt, math.degrees(math.acos(min(1.0, math.cos(rpy[0]) * math.cos(rpy[1])))))
        if frame.time_s >= OBSERVER_WARMUP_S and tel.stability.margin < min_margin:
            min_margin, min_margin_t_s = tel.stability.margin, frame.time_s
        for e in tel.events:
            counts[e.kind] = counts.get(e.kind, 0) + 1
            events.append({"t_s": e.time_s, "kind": e.kind, "message": e.message})
        feet = sim.foot_positions_w()
        levels = resting_levels(feet, stairs, r)
        if (levels >= 0).all():
            if up < stairs.steps:
                up = max(up, int(levels.min()))
            elif stairs.down and frame.body_pos_w_m[0] > risers[stairs.steps - 1]:
                down_low = min(down_low, int(levels.max()))
        for leg in np.flatnonzero(levels >= 0):
            min_edge = min(min_edge, float(np.abs(risers - feet[leg, 0]).min()))
        if controller.on_stairs and not on_stairs_seen:  # mid-stairs: a carrying gait must be refused
            on_stairs_seen, carry_refusal = True, controller.carry_refusal(Gait.CARRY_ONE)
        loaded = frame.foot_force_w_n[:, 2] > LOADED_FOOT_N
        if frame.time_s >= OBSERVER_WARMUP_S and loaded.sum() >= 3:
            hull = convex_hull(feet[loaded, :2])
            min_cog = min(min_cog, float(edge_distances(sim.cog_w()[:2], hull).min()) if len(hull) >= 3 else 0.0)
        if frame.time_s >= next_record:
            next_record += RECORD_PERIOD_S
            series["t_s"].append(frame.time_s)
            series["body_z_m"].append(float(frame.body_pos_w_m[2]))
            series["pitch_deg"].append(math.degrees(float(rpy[1])))
            series["feet_z_m"].append(feet[:, 2].copy())
            series["margin"].append(float(tel.stability.margin))
        if fell or frame.body_pos_w_m[0] >= spec.distance_m or (not stairs.down and up == stairs.steps):
            break  # fell, past the stairs, or (no way down) all six feet on the landing
    wall_s = time.perf_counter() - wall_start
    pitch = np.array(series["pitch_deg"])
    summary = {
        "scenario": "stairs",
        "gait": Gait.STAIRS.value,
        "steps": stairs.steps,
        "rise_m": stairs.rise_m,
        "run_m": stairs.run_m,
        "landing_m": stairs.landing_m,
        "down": stairs.down,
        "stairs_from_map": spec.use_map,
        "stairs_seen": {
            "risers_x_m": list(profile.riser_s_m),
            "rises_m": list(profile.rise_m),
        },
        "speed_command_mps": spec.speed_mps,
        "step_period_s": spec.step_period_s,
        "body_height_m": spec.params.body_height_m,
        "clearance_m": spec.clearance_m,
        "fell": fell,
        "steps_climbed_up": up,
        "steps_climbed_down": (stairs.steps - down_low) if stairs.down and up == stairs.steps else 0,
        "reached_end": bool(frame.body_pos_w_m[0] >= spec.distance_m or (not stairs.down and up == stairs.steps)),
        "min_margin": min_margin,
        "min_margin_t_s": min_margin_t_s,
        "min_cog_margin_m": min_cog,
        "min_edge_distance_m": min_edge,
        "max_body_tilt_deg": max_tilt,
        "max_nose_up_deg": float(-pitch.min()) if len(pitch) else 0.0,
        "max_nose_down_deg": float(pitch.max()) if len(pitch) else 0.0,
        "max_body_z_m": float(max(series["body_z_m"], default=0.0)),
        "on_stairs_seen": on_stairs_seen,
        "carry_refusal_on_stairs": carry_refusal,
        "event_counts": counts,
        "events": events,
        "duration_s": frame.time_s,
        "wall_s": wall_s,
        "sim_rtf": frame.time_s / wall_s,
    }
    arrays = {k: np.array(v) for k, v in series.items()}
    return summary, arrays


def plot_stairs(series: dict[str, np.ndarray], path: Path) -> None:
    """Body z and pitch, and each foot's z, against time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = series["t_s"]
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), dpi=100, sharex=True)
    axes[0].plot(t, series["body_z_m"], color="k")
    axes[0].set_ylabel("body z [m]")
    axes[1].plot(t, series["pitch_deg"], color="tab:blue")
    axes[1].set_ylabel("pitch [deg] (+ nose down)")
    feet = series["feet_z_m"]
    for leg in range(N_LEGS):
        axes[2].plot(t, feet[:, leg], label=f"foot {leg + 1}", lw=0.8)
    axes[2].set_ylabel("foot z [m]")
    axes[2].legend(loc="upper right", ncol=3, fontsize=7)
    axes[2].set_xlabel("time [s]")
    axes[0].set_title("climbing-stairs gait")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
