"""Scenario ``stand``: the joint servo holds the nominal stance on flat ground."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from backend.control.servo import JointServo, ServoConfig
from backend.frames import ActuatorCommand
from backend.scenarios.common import has_fallen
from backend.world.sim import SimRobot
from robot_model.geometry import GRAVITY_MPS2, RobotGeometry
from robot_model.kinematics import body_fk, nominal_feet_in_leg_frames, nominal_stance_q

SETTLE_S = 0.5  # statistics start once the contacts have settled


def run_stand(geom: RobotGeometry, duration_s: float, servo_config: ServoConfig | None = None) -> dict[str, Any]:
    """Stand for ``duration_s`` seconds and return the summary written to summary.json."""
    if not (np.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration_s!r}")
    sim = SimRobot(geom)
    servo = JointServo.for_robot(geom, servo_config)
    q_ref = nominal_stance_q(geom)
    frame = sim.read()
    heights, force_sums, loop_max, track_max = [], [], 0.0, 0.0
    fell = False
    n_ticks = max(1, round(duration_s / sim.config.control_dt_s))
    wall_start = time.perf_counter()
    for _ in range(n_ticks):
        out = servo.update(frame.actuator_pos_m, frame.actuator_vel_mps, q_ref)
        frame = sim.step(ActuatorCommand(out.force_n))
        fell = fell or has_fallen(frame, geom)
        if frame.time_s >= min(SETTLE_S, 0.5 * duration_s):
            heights.append(frame.body_pos_w_m[2])
            force_sums.append(frame.foot_force_w_n[:, 2].sum())
            loop_max = max(loop_max, float(sim.loop_errors_m().max()))
            track_max = max(track_max, float(np.abs(out.tracking_error_m).max()))
    wall_s = time.perf_counter() - wall_start
    fk_feet = body_fk(
        geom, frame.body_pos_w_m, sim.body_rotation(), frame.actuator_pos_m, nominal_feet_in_leg_frames(geom)
    )
    fk_error = np.linalg.norm(fk_feet - sim.foot_positions_w(), axis=1).max()
    heights_a = np.array(heights)
    return {
        "scenario": "stand",
        "duration_s": frame.time_s,
        "fell": fell,
        "body_height_m": float(heights_a.mean()),
        "body_height_std_m": float(heights_a.std()),
        "standing_height_target_m": geom.body.standing_height_m,
        "max_loop_error_m": loop_max,
        "foot_force_sum_n": float(np.mean(force_sums)),
        "foot_force_z_n": frame.foot_force_w_n[:, 2],
        "weight_n": sim.total_mass_kg * GRAVITY_MPS2,
        "max_tracking_error_m": track_max,
        "max_fk_error_m": float(fk_error),
        "actuator_pos_m": frame.actuator_pos_m,
        "sim_rtf": frame.time_s / wall_s,
    }
