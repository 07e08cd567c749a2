"""UP-2UPS leg kinematics tested as math: round trips, finite differences, known cases."""

import numpy as np
import pytest

from robot_model.kinematics import feet_in_leg_frames, nominal_feet_in_leg_frames, nominal_stance_q
from robot_model.leg import (
    WorkspaceError,
    cone_angles_rad,
    leg_fk,
    leg_ik,
    leg_jacobian,
    leg_jacobian_inverse,
    limit_margins,
    reachable_leg_ik,
    theta_jacobians,
)
from robot_model.rotations import rot_y

N_POINTS = 1000


def _reachable_targets(geom, rng, leg, n=N_POINTS):
    """n random reachable foot targets (leg frame) around leg's nominal foothold."""
    centre = nominal_feet_in_leg_frames(geom)[leg]
    found = []
    while sum(len(f) for f in found) < n:
        cand = centre + rng.uniform(-0.35, 0.35, size=(4 * n, 3))
        ok = np.all(limit_margins(leg_ik(cand, geom.leg)) > 0.0, axis=-1)
        found.append(cand[ok])
    return np.concatenate(found)[:n]


@pytest.mark.parametrize("leg", range(6))
def test_leg_ik_fk_round_trip_below_1e9(geom, rng, leg):
    targets = _reachable_targets(geom, rng, leg)
    q = leg_ik(targets, geom.leg).q_m
    feet = leg_fk(q, geom.leg, nominal_feet_in_leg_frames(geom)[leg])
    assert np.max(np.linalg.norm(feet - targets, axis=-1)) < 1e-9


def test_leg_jacobian_inverse_matches_finite_differences(geom, rng):
    targets = _reachable_targets(geom, rng, 0, n=200)
    analytic = leg_jacobian_inverse(leg_ik(targets, geom.leg))
    eps = 1e-6
    numeric = np.empty_like(analytic)
    for j in range(3):
        step = np.zeros(3)
        step[j] = eps
        numeric[..., j] = (leg_ik(targets + step, geom.leg).q_m - leg_ik(targets - step, geom.leg).q_m) / (2 * eps)
    rel = np.linalg.norm(numeric - analytic, axis=(-2, -1)) / np.linalg.norm(analytic, axis=(-2, -1))
    assert rel.max() < 1e-6


def test_leg_jacobian_matches_finite_differences_of_fk(geom, rng):
    targets = _reachable_targets(geom, rng, 2, n=100)
    pose = leg_ik(targets, geom.leg)
    analytic = leg_jacobian(pose)
    eps = 1e-6
    numeric = np.empty_like(analytic)
    for j in range(3):
        step = np.zeros(3)
        step[j] = eps
        plus = leg_fk(pose.q_m + step, geom.leg, targets)
        minus = leg_fk(pose.q_m - step, geom.leg, targets)
        numeric[..., j] = (plus - minus) / (2 * eps)
    rel = np.linalg.norm(numeric - analytic, axis=(-2, -1)) / np.linalg.norm(analytic, axis=(-2, -1))
    assert rel.max() < 1e-6
    np.testing.assert_allclose(
        analytic @ leg_jacobian_inverse(pose), np.broadcast_to(np.eye(3), analytic.shape), atol=1e-12
    )


def test_leg_theta_jacobians_compose_to_leg_jacobian(geom, rng):
    pose = leg_ik(_reachable_targets(geom, rng, 4, n=50), geom.leg)
    a, b = theta_jacobians(pose)
    np.testing.assert_allclose(a @ np.linalg.inv(b), leg_jacobian(pose), atol=1e-12)


def test_leg_ik_reproduces_reference_extensions(geom):
    """DESIGN.md 3: with foot-sphere centres 0.82 m below the hip plane the extensions are
    (0.201, 0.174, 0.186) m for a front leg and 0.164 m for a middle leg."""
    feet_b = geom.nominal_feet_in_body - [0.0, 0.0, geom.leg.foot_radius_m]
    q = leg_ik(feet_in_leg_frames(geom, np.zeros(3), np.eye(3), feet_b), geom.leg).q_m
    np.testing.assert_allclose(q[0], [0.201, 0.174, 0.186], atol=0.0015)
    np.testing.assert_allclose(q[2], [0.164, 0.164, 0.164], atol=0.0015)
    np.testing.assert_allclose(q[1], q[0][[0, 2, 1]], atol=1e-12)  # the mirror leg swaps chains 2 and 3


def test_leg_ik_known_case_straight_leg(geom):
    """alpha = beta = 0: the foot is at (l1 + sx, sy, 0) and both UPS limbs are symmetric."""
    leg = geom.leg
    l1 = leg.up_home_length_m + 0.1
    foot = np.array([l1 + leg.foot_in_thigh[0], leg.foot_in_thigh[1], 0.0])
    pose = leg_ik(foot, leg)
    assert pose.alpha_rad == pytest.approx(0.0, abs=1e-15)
    assert pose.beta_rad == pytest.approx(0.0, abs=1e-15)
    assert pose.q_m[0] == pytest.approx(0.1, abs=1e-15)
    s = leg.ups_s_in_thigh[0] + [l1, 0, 0]
    assert pose.limb_lengths_m[0] == pytest.approx(np.linalg.norm(s - leg.ups_u_in_leg[0]), abs=1e-15)
    assert pose.q_m[1] == pytest.approx(pose.q_m[2], abs=1e-15)
    assert cone_angles_rad(pose)[0] == pytest.approx(0.0, abs=1e-7)


def test_leg_nominal_stance_inside_middle_60_percent_of_stroke(geom):
    q = nominal_stance_q(geom)
    stroke = geom.leg.stroke_m
    assert np.all(q > 0.2 * stroke) and np.all(q < 0.8 * stroke), q
    assert np.rad2deg(cone_angles_rad(leg_ik(nominal_feet_in_leg_frames(geom), geom.leg))).max() < 15.0


@pytest.mark.parametrize(
    ("offset", "limit"),
    [
        ([0.40, 0.0, 0.0], "actuator 1 stroke"),  # too far along the leg
        ([-0.25, 0.0, 0.0], "actuator 1 stroke"),  # pulled in past full retraction
    ],
)
def test_leg_unreachable_target_names_violated_limit(geom, offset, limit):
    target = nominal_feet_in_leg_frames(geom)[0] + offset
    with pytest.raises(WorkspaceError, match=limit):
        reachable_leg_ik(target, geom.leg, leg_label="leg 1")


def test_leg_target_beyond_cone_names_u1_cone(geom):
    """Same reach as the nominal foot, swung 50 deg about leg y: only the cones can stop it."""
    target = rot_y(np.deg2rad(50.0)) @ nominal_feet_in_leg_frames(geom)[0]
    with pytest.raises(WorkspaceError, match=r"leg 1: .*U1 cone: \d+\.\d deg exceeds 45\.0 deg"):
        reachable_leg_ik(target, geom.leg, leg_label="leg 1")


def test_leg_reachable_target_passes(geom):
    pose = reachable_leg_ik(nominal_feet_in_leg_frames(geom)[0], geom.leg)
    assert pose.q_m.shape == (3,)


@pytest.mark.parametrize("bad", [[np.nan, 0.0, 0.0], [np.inf, 0.1, 0.1]])
def test_leg_ik_rejects_non_finite_targets(geom, bad):
    with pytest.raises(ValueError, match="finite"):
        leg_ik(np.array(bad), geom.leg)


def test_leg_ik_rejects_degenerate_and_misshaped_targets(geom):
    with pytest.raises(WorkspaceError, match="U1 axis"):
        leg_ik(np.zeros(3), geom.leg)
    with pytest.raises(ValueError, match="shape"):
        leg_ik(np.zeros(2), geom.leg)


def test_leg_fk_rejects_garbage_and_impossible_lengths(geom):
    with pytest.raises(ValueError, match="finite"):
        leg_fk(np.array([np.nan, 0.1, 0.1]), geom.leg)
    with pytest.raises(ValueError, match="shape"):
        leg_fk(np.zeros(4), geom.leg)
    with pytest.raises(WorkspaceError, match="did not converge"):
        leg_fk(np.array([0.0, 5.0, -5.0]), geom.leg)
