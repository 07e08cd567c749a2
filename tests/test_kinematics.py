"""Whole-body kinematics, paper eqs (1)-(7)."""

import numpy as np
import pytest

from robot_model.kinematics import (
    body_fk,
    body_ik,
    check_reachable,
    foot_velocities,
    nominal_feet_in_leg_frames,
    support_leg_rates,
)
from robot_model.leg import WorkspaceError
from robot_model.rotations import exp_so3, rpy_to_mat


def _random_body_pose(geom, rng):
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m]) + rng.uniform(-0.04, 0.04, 3)
    R0 = rpy_to_mat(*rng.uniform(-0.08, 0.08, 3))
    feet = np.array([0, 0, 0]) + geom.nominal_feet_in_body * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m]
    return p0, R0, feet


def test_kinematics_eq1_round_trip(geom, rng):
    for _ in range(20):
        p0, R0, feet = _random_body_pose(geom, rng)
        q = body_ik(geom, p0, R0, feet).q_m
        np.testing.assert_allclose(body_fk(geom, p0, R0, q), feet, atol=1e-10)


def test_kinematics_eq7_matches_numerically_differentiated_ik(geom, rng):
    """Feet fixed, body moving with a random twist: eq (7) equals d/dt of the IK."""
    for _ in range(20):
        p0, R0, feet = _random_body_pose(geom, rng)
        v0, w0 = rng.normal(scale=0.1, size=3), rng.normal(scale=0.2, size=3)
        analytic = support_leg_rates(geom, p0, R0, feet, v0, w0)
        dt = 1e-6

        def q_at(t, p0=p0, R0=R0, v0=v0, w0=w0, feet=feet):
            return body_ik(geom, p0 + v0 * t, exp_so3(w0 * t) @ R0, feet).q_m

        numeric = (q_at(dt) - q_at(-dt)) / (2 * dt)
        np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-9)


def test_kinematics_eq3_foot_velocity_matches_numerical_fk(geom, rng):
    p0, R0, feet = _random_body_pose(geom, rng)
    pose = body_ik(geom, p0, R0, feet)
    v0, w0, q_dot = rng.normal(scale=0.1, size=3), rng.normal(scale=0.2, size=3), rng.normal(scale=0.05, size=(6, 3))
    analytic = foot_velocities(geom, p0, R0, pose, v0, w0, q_dot)
    dt = 1e-6
    guess = nominal_feet_in_leg_frames(geom)

    def feet_at(t):
        return body_fk(geom, p0 + v0 * t, exp_so3(w0 * t) @ R0, pose.q_m + q_dot * t, guess)

    np.testing.assert_allclose(analytic, (feet_at(dt) - feet_at(-dt)) / (2 * dt), atol=1e-8)


def test_kinematics_support_legs_keep_feet_still_at_zero_twist(geom, rng):
    p0, R0, feet = _random_body_pose(geom, rng)
    np.testing.assert_allclose(support_leg_rates(geom, p0, R0, feet, np.zeros(3), np.zeros(3)), 0.0, atol=1e-15)


def test_kinematics_unreachable_body_pose_names_leg_and_limit(geom):
    feet = geom.nominal_feet_in_body * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m]
    too_high = np.array([0.0, 0.0, 1.3])
    with pytest.raises(WorkspaceError, match=r"leg 1 \(front-left\): actuator 1 stroke"):
        check_reachable(geom, body_ik(geom, too_high, np.eye(3), feet))
    check_reachable(geom, body_ik(geom, np.array([0, 0, geom.body.standing_height_m]), np.eye(3), feet))
