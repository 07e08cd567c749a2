"""Scenarios ``carry-one`` and ``carry-two``: take up a load, walk carrying it, put it down (paper 4.1.2).

The simulation holds a real object: 5 kg at foot 1 (carry-one) or a 15 kg box
between feet 1 and 2 (carry-two), welded to the feet (robot_model.mjcf), so it
loads the legs and moves the true centre of mass. The robot stands, switches
to the carrying gait at rest (take-up: COG shift, then the held feet rise),
walks until it has covered the distance, and switches back to the tripod
(put-down).

Measured (ground truth from MuJoCo where it says so):
- ``fell``, ``distance_m`` (body, from the end of the take-up to the end of the walk);
- ``payload_dropped``: the object left its grip (a grip site more than
  DROP_DISTANCE_M from its foot) or touched the ground, at any tick;
- ``min_margin``: the observer's margin (eq 25, ZMP from the foot forces)
  from the take-up to the put-down;
- ``min_margin_at_lift``: at the instant each walking leg lifts (its observed
  contact goes off while it swings), eq (25) for the ZMP of the filtered foot
  forces of the legs that stay down (eq 24, at the MuJoCo foot positions)
  against their polygon, over that pattern's H; the smallest. ``min_margin_during_swings``: the observer's own
  margin (its contact set) over the whole swings, the smallest: a support
  carrying little flickers out of contact (below 15 N) and the margin drops to 0.
  ``min_cog_edge_at_lift_m``: the true COM's (robot and object) distance to the
  nearest edge of the remaining feet's polygon at each lift instant, the smallest;
- ``cog_shift_tracking_error_m``: max horizontal |(c_d(t) - c_d(t0)) -
  (c(t) - c(t0))| over each COG shift from its start t0: how the true COM's
  motion follows the planned COG trajectory (eqs 10-16 at work);
  ``cog_tracking_error_m``: max horizontal |planned COG - true COM| during the
  shifts, each relative to the mean of the support feet (planned: c_d(t) and the
  planned feet in the controller's frame; true: MuJoCo's COM of robot and
  object, MuJoCo's feet); it also holds the stance error the crawl has built up
  (ball feet roll as the legs turn, feet land where a loaded leg's deflection
  puts them); ``cog_tracking_error_world_m``: the same in the world frame, which
  also counts the drift of the controller's odometry frame.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.control.carry import CarryConfig, payload_for
from backend.control.controller import Command, Controller
from backend.control.gaits import CARRY_GAITS, PHASE_TABLES, Gait, LegPhase
from backend.control.stability import convex_hull, edge_distances, margin, zmp_from_forces
from backend.recording.scenario import scenario_recording
from backend.recording.tap import NO_RECORDING, Tap
from backend.scenarios.common import has_fallen
from backend.world.sim import SimRobot
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.mjcf import HeldObject

DROP_DISTANCE_M = 0.05  # a grip site this far from its foot: the object has slipped out
SETTLE_S = 0.6  # stand first: the observer's margin is trusted after its warm-up
PUT_DOWN_S = 4.0  # after the walk: time to lower the load and step back into the tripod stance


@dataclass(frozen=True, kw_only=True)
class CarrySpec:
    gait: Gait = Gait.CARRY_ONE
    vx_mps: float = 0.05  # asked for; the crawl limits it to its stride
    distance_m: float = 2.0  # walk until the body has covered this
    max_duration_s: float = 150.0
    put_down: bool = True

    def __post_init__(self) -> None:
        if self.gait not in CARRY_GAITS:
            raise ValueError(f"carry scenario needs a carrying gait, got {self.gait.value}")
        for name in ("vx_mps", "distance_m", "max_duration_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")


def held_object(gait: Gait, config: CarryConfig) -> HeldObject:
    """The simulation's object for a carrying gait: the same mass and place as the controller's model."""
    payload = payload_for(gait, config)
    return HeldObject(payload.mass_kg, payload.half_size_m, payload.legs, payload.offset_body_m)


def run_carry(
    geom: RobotGeometry, spec: CarrySpec, config: CarryConfig | None = None, recording: Tap = NO_RECORDING
) -> dict[str, Any]:
    """Take up, walk, put down; return the summary (module docstring)."""
    config = config or CarryConfig()
    sim = SimRobot(geom, held=held_object(spec.gait, config))
    controller = Controller(geom, control_dt_s=sim.config.control_dt_s, carry_config=config)
    frame = sim.read()
    controller.reset(frame)
    recorded = scenario_recording(recording, spec.gait.value, sim, controller)  # --record
    walking_legs = PHASE_TABLES[spec.gait].walking_legs if spec.gait is Gait.CARRY_TWO else None
    watched = sorted(walking_legs or (frozenset(range(N_LEGS)) - {config.held_leg}))
    fell = dropped = False
    max_grip = 0.0
    margins: list[float] = []
    lift_margins: list[float] = []
    lift_edges: list[float] = []
    tracking: list[float] = []
    tracking_world: list[float] = []
    tracking_shift: list[float] = []
    swing_margins: list[float] = []
    shift_start = None
    lifting: set[int] = set()
    events: list[dict[str, Any]] = []
    phases = (LegPhase.STANCE,) * N_LEGS
    stage, start_xy, walk_end_xy = "stand", None, None
    t_walk_end = math.inf
    wall_start = time.perf_counter()
    for _ in range(round(spec.max_duration_s / sim.config.control_dt_s)):
        t = frame.time_s
        carry = controller.planner.carry
        if stage == "stand" and t >= SETTLE_S:
            stage = "take-up"
        if stage == "take-up" and carry.held_legs:
            stage, start_xy = "walk", frame.body_pos_w_m[:2].copy()
        if stage == "walk" and np.hypot(*(frame.body_pos_w_m[:2] - start_xy)) >= spec.distance_m:
            stage, walk_end_xy, t_walk_end = "put-down", frame.body_pos_w_m[:2].copy(), t
            if not spec.put_down:
                break
        if stage == "put-down" and t >= t_walk_end + PUT_DOWN_S and carry.carrying is None:
            break
        command = {
            "stand": Command(),
            "take-up": Command(gait=spec.gait),
            "walk": Command(spec.vx_mps, gait=spec.gait),
            "put-down": Command(gait=Gait.TRIPOD),
        }[stage]
        actuators, tel = controller.step(frame, command)
        frame = sim.step(actuators)
        if recorded is not None:
            recorded.tick(command, tel, frame)
        fell = fell or has_fallen(frame, geom)
        grip = sim.payload_grip_error_m()
        max_grip = max(max_grip, grip)
        dropped = dropped or grip > DROP_DISTANCE_M or sim.payload_on_ground()
        events += [{"t_s": e.time_s, "kind": e.kind, "message": e.message} for e in tel.events]
        if stage != "stand":
            margins.append(tel.stability.margin)
        planned = carry.planned_cog(tel.time_s)
        if planned is None:
            shift_start = None
        else:
            if shift_start is None:
                shift_start = (planned.copy(), sim.system_cog_w()[:2].copy())
            moved = (planned - shift_start[0]) - (sim.system_cog_w()[:2] - shift_start[1])
            tracking_shift.append(float(np.hypot(*moved)))
            supports = [i for i in range(N_LEGS) if tel.leg_phase[i] is LegPhase.STANCE]
            planned_feet = controller.plan.feet_w_m[supports, :2].mean(axis=0)
            true_feet = sim.foot_positions_w()[supports, :2].mean(axis=0)
            true_cog = sim.system_cog_w()[:2]
            tracking.append(float(np.hypot(*((planned - planned_feet) - (true_cog - true_feet)))))
            tracking_world.append(float(np.hypot(*(planned - true_cog))))
        for leg in watched:
            if tel.leg_phase[leg] is LegPhase.SWING and phases[leg] is LegPhase.STANCE:  # a lift
                feet = sim.foot_positions_w()
                supports = [i for i in range(N_LEGS) if tel.leg_phase[i] is LegPhase.STANCE]
                hull = convex_hull(feet[supports, :2])
                lift_edges.append(float(edge_distances(sim.system_cog_w()[:2], hull).min()))
            if tel.leg_phase[leg] is LegPhase.SWING and phases[leg] is LegPhase.STANCE:
                lifting.add(leg)
            if leg in lifting and not tel.contact[leg]:  # it is off the ground
                lifting.discard(leg)
                feet = sim.foot_positions_w()
                supports = [i for i in range(N_LEGS) if tel.leg_phase[i] is LegPhase.STANCE]
                zmp = zmp_from_forces(feet[supports, :2], tel.stability.force_filtered_n[supports])
                hull = convex_hull(feet[supports, :2])
                lift_margins.append(margin(zmp, hull, controller.observer.reference(frozenset(supports))))
            if tel.leg_phase[leg] is LegPhase.SWING and not tel.contact[leg]:
                swing_margins.append(tel.stability.margin)
        phases = tel.leg_phase
    wall_s = time.perf_counter() - wall_start
    end_xy = walk_end_xy if walk_end_xy is not None else frame.body_pos_w_m[:2]
    distance = 0.0 if start_xy is None else float(np.hypot(*(end_xy - start_xy)))
    walk_s = (t_walk_end if math.isfinite(t_walk_end) else frame.time_s) - SETTLE_S
    summary: dict[str, Any] = {
        "scenario": spec.gait.value,
        "payload_kg": payload_for(spec.gait, config).mass_kg,
        "held_legs": [leg + 1 for leg in payload_for(spec.gait, config).legs],
        "fell": fell,
        "distance_m": distance,
        "reached_distance": distance >= spec.distance_m,
        "mean_speed_mps": distance / walk_s if walk_s > 0 else 0.0,
        "payload_dropped": dropped,
        "max_grip_error_m": max_grip,
        "min_margin": float(min(margins)) if margins else None,
        "min_margin_at_lift": float(min(lift_margins)) if lift_margins else None,
        "min_margin_during_swings": float(min(swing_margins)) if swing_margins else None,
        "min_cog_edge_at_lift_m": float(min(lift_edges)) if lift_edges else None,
        "lifts": len(lift_edges),
        "put_down": controller.planner.carry.carrying is None,
        "duration_s": frame.time_s,
        "events": [e for e in events if e["kind"] in ("gait", "carry", "refused", "stride")],
        "sim_rtf": frame.time_s / wall_s,
    }
    if spec.gait is Gait.CARRY_TWO:
        summary["cog_shift_tracking_error_m"] = float(max(tracking_shift)) if tracking_shift else None
        summary["cog_tracking_error_m"] = float(max(tracking)) if tracking else None
        summary["cog_tracking_error_world_m"] = float(max(tracking_world)) if tracking_world else None
    return summary
