"""COG tracking of the carrying gaits (backend.control.cog_tracking): the encoder COG, the integral offset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control.carry import CarryConfig, payload_for
from backend.control.carry_model import cog_with_payload
from backend.control.cog_tracking import CogTracker, CogTrackingConfig, measured_cog_offset, planned_cog_offset
from backend.control.gaits import Gait, LegPhase
from backend.control.planner import BodyVelocity, PlannedState
from robot_model.kinematics import body_ik
from robot_model.rotations import rpy_to_mat

DT_S = 0.002
PHASES = (LegPhase.HELD, LegPhase.HELD, LegPhase.STANCE, LegPhase.STANCE, LegPhase.STANCE, LegPhase.SWING)


def _plan(geom, yaw: float = 0.0, roll_pitch=(0.0, 0.0)) -> PlannedState:
    p0 = np.array([0.3, -0.2, geom.body.standing_height_m])
    R = rpy_to_mat(roll_pitch[0], roll_pitch[1], yaw)
    feet = p0 + geom.nominal_feet_in_body @ rpy_to_mat(0.0, 0.0, yaw).T
    feet[:2, 2] += 0.12  # the held feet up
    feet[5, 2] += 0.05  # leg 6 swinging
    return PlannedState(
        time_s=0.0,
        body_pos_w_m=p0,
        body_yaw_rad=yaw,
        body_rot_w=R,
        body_vel_w_mps=np.zeros(3),
        body_angvel_w_rad_s=np.zeros(3),
        feet_w_m=feet,
        feet_vel_w_mps=np.zeros((6, 3)),
        phases=PHASES,
        gait=Gait.CARRY_TWO,
        step_index=0,
        step_fraction=0.5,
        command=BodyVelocity(),
    )


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_cog_tracking_encoders_of_the_planned_pose_see_the_planned_cog(geom, yaw):
    """Round trip: actuators at the IK of the planned state, IMU at its tilt -> zero COG error, whatever the
    heading (the measured COG lives in the heading frame, the plan in the world)."""
    payload = payload_for(Gait.CARRY_TWO, CarryConfig())
    tilt = (0.03, -0.02)
    plan = _plan(geom, yaw, tilt)
    q = body_ik(geom, plan.body_pos_w_m, plan.body_rot_w, plan.feet_w_m).q_m
    cog = cog_with_payload(geom, plan.body_pos_w_m, plan.body_rot_w, plan.feet_w_m, payload)[:2]
    planned = planned_cog_offset(plan, cog)
    measured = measured_cog_offset(geom, q, np.array(tilt), [2, 3, 4], payload)
    assert np.allclose(planned, measured, atol=1e-9)
    assert np.hypot(*planned) > 0.05  # a real offset: the box pulls the COG ahead of the rear feet


def test_cog_tracking_integrates_the_error_moves_body_and_held_feet_and_clips(geom):
    payload = payload_for(Gait.CARRY_TWO, CarryConfig())
    cfg = CogTrackingConfig(gain_per_s=8.0, max_offset_m=0.02)
    tracker = CogTracker(geom, cfg, dt_s=DT_S)
    plan = _plan(geom, yaw=math.pi / 2)
    q = body_ik(geom, plan.body_pos_w_m, plan.body_rot_w, plan.feet_w_m).q_m
    cog = cog_with_payload(geom, plan.body_pos_w_m, plan.body_rot_w, plan.feet_w_m, payload)[:2]
    lagging = cog + np.array([0.0, 0.01])  # c_d 1 cm ahead of where the body is, along the heading (+y)
    out = tracker.update(plan, q, np.zeros(2), payload, lagging)
    assert np.allclose(tracker.error_m, [0.01, 0.0], atol=1e-9)  # heading frame: ahead
    assert np.allclose(tracker.offset_w_m, [0.0, 8.0 * DT_S * 0.01], atol=1e-12)  # world: +y
    assert np.allclose(out.body_pos_w_m - plan.body_pos_w_m, [*tracker.offset_w_m, 0.0])
    assert np.allclose(out.feet_w_m[:2] - plan.feet_w_m[:2], [*tracker.offset_w_m, 0.0])  # held feet move
    assert np.array_equal(out.feet_w_m[2:], plan.feet_w_m[2:])  # support and swing feet stay
    assert np.allclose(out.body_vel_w_mps[:2], [0.0, 8.0 * 0.01])
    for _ in range(2000):  # a constant error: the offset stops at its limit
        tracker.update(plan, q, np.zeros(2), payload, lagging)
    assert math.isclose(float(np.hypot(*tracker.offset_w_m)), 0.02, rel_tol=1e-9)


def test_cog_tracking_holds_between_shifts_and_releases_after_the_load(geom):
    payload = payload_for(Gait.CARRY_TWO, CarryConfig())
    tracker = CogTracker(geom, CogTrackingConfig(release_time_s=0.5), dt_s=DT_S)
    plan = _plan(geom)
    q = body_ik(geom, plan.body_pos_w_m, plan.body_rot_w, plan.feet_w_m).q_m
    tracker.offset_w_m = np.array([0.01, -0.005])
    tracker.update(plan, q, np.zeros(2), payload, None)  # a leg swings: held
    assert np.array_equal(tracker.offset_w_m, [0.01, -0.005]) and not tracker.error_m.any()
    for _ in range(250):  # 0.5 s after the put-down: one time constant
        out = tracker.update(plan, q, np.zeros(2), None, None)
    assert np.allclose(tracker.offset_w_m, np.array([0.01, -0.005]) * math.exp(-1.0), rtol=1e-9)
    assert np.allclose(out.body_vel_w_mps[:2], -tracker.offset_w_m / 0.5)
    for _ in range(5000):
        out = tracker.update(plan, q, np.zeros(2), None, None)
    assert not tracker.active and out is plan


@pytest.mark.parametrize("field, bad", [("gain_per_s", -1.0), ("gain_per_s", float("nan")), ("max_offset_m", 1.0)])
def test_cog_tracking_config_rejects_bad_values(field, bad):
    with pytest.raises(ValueError, match=field):
        CogTrackingConfig(**{field: bad})
