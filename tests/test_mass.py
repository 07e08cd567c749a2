"""Mass model and COG Jacobian (paper eqs 10-16)."""

import numpy as np

from robot_model.kinematics import body_ik, nominal_feet_in_leg_frames
from robot_model.mass import cog_jacobian, cog_world, cog_world_from_q, leg_part_masses_kg
from robot_model.rotations import exp_so3, rpy_to_mat


def test_mass_total_and_leg_share(geom):
    assert abs(geom.total_mass_kg - 130.0) <= 5.0
    leg_total = 6 * leg_part_masses_kg(geom).sum()
    assert leg_total / geom.total_mass_kg >= 0.40
    assert leg_part_masses_kg(geom).sum() == geom.leg_mass_kg


def test_mass_cog_below_hip_plane_as_designed(geom):
    """DESIGN.md 3: the whole-robot COG is ~0.165 m below the hip plane."""
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    feet = p0 + geom.nominal_feet_in_body
    c = cog_world(geom, p0, np.eye(3), body_ik(geom, p0, np.eye(3), feet))
    assert abs((p0[2] - c[2]) - 0.165) < 0.01
    assert abs(c[1]) < 1e-12  # the robot is symmetric about its x-z plane


def test_mass_cog_jacobian_matches_finite_differences(geom, rng):
    p0 = np.array([0.02, -0.01, 0.80])
    R0 = rpy_to_mat(0.05, -0.04, 0.3)
    feet = p0 + geom.nominal_feet_in_body @ R0.T + rng.uniform(-0.05, 0.05, (6, 3))
    pose = body_ik(geom, p0, R0, feet)
    jac = cog_jacobian(geom, p0, R0, pose)
    guess = nominal_feet_in_leg_frames(geom)
    eps = 1e-6
    numeric = np.empty_like(jac)
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        numeric[:, j] = (cog_world(geom, p0 + d, R0, pose) - cog_world(geom, p0 - d, R0, pose)) / (2 * eps)
        numeric[:, 3 + j] = (
            cog_world(geom, p0, exp_so3(d) @ R0, pose) - cog_world(geom, p0, exp_so3(-d) @ R0, pose)
        ) / (2 * eps)
    for k in range(18):
        dq = np.zeros(18)
        dq[k] = eps
        dq = dq.reshape(6, 3)
        plus = cog_world_from_q(geom, p0, R0, pose.q_m + dq, guess)
        minus = cog_world_from_q(geom, p0, R0, pose.q_m - dq, guess)
        numeric[:, 6 + k] = (plus - minus) / (2 * eps)
    np.testing.assert_allclose(jac, numeric, rtol=1e-6, atol=1e-9)
