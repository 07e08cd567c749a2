"""Quintic segments (paper eq 17) and swing trajectories."""

import numpy as np
import pytest

from backend.control.trajectory import SWING_LIFT_FRACTION, Quintic, SwingTrajectory, quintic_blend


def test_quintic_eq17_boundary_conditions_and_midpoint():
    q = Quintic.rest_to_rest([0.0, 1.0], [0.3, -1.0], 2.0)
    for t, expected in ((0.0, [0.0, 1.0]), (2.0, [0.3, -1.0]), (1.0, [0.15, 0.0])):
        pos, vel, acc = q(t)
        np.testing.assert_allclose(pos, expected, atol=1e-12)
        if t in (0.0, 2.0):
            np.testing.assert_allclose(vel, 0.0, atol=1e-12)
            np.testing.assert_allclose(acc, 0.0, atol=1e-12)
    # peak velocity of eq (17) is 15/8 of the mean, at the midpoint
    np.testing.assert_allclose(q(1.0)[1], 1.875 * np.array([0.3, -2.0]) / 2.0, atol=1e-12)


def test_quintic_matches_eq17_closed_form():
    q = Quintic.rest_to_rest([0.2], [1.2], 3.0)
    for s in np.linspace(0, 1, 11):
        expected = 0.2 + 1.0 * (10 * s**3 - 15 * s**4 + 6 * s**5)
        assert q(3.0 * s)[0][0] == pytest.approx(expected, abs=1e-12)


def test_quintic_general_boundary_conditions_and_derivatives(rng):
    p0, v0, a0, p1, v1, a1 = rng.normal(size=(6, 4))
    q = Quintic.through(p0, v0, a0, p1, v1, a1, 1.7)
    for t, (p, v, a) in ((0.0, (p0, v0, a0)), (1.7, (p1, v1, a1))):
        pos, vel, acc = q(t)
        np.testing.assert_allclose(pos, p, atol=1e-12)
        np.testing.assert_allclose(vel, v, atol=1e-11)
        np.testing.assert_allclose(acc, a, atol=1e-10)
    h = 1e-6
    for t in (0.3, 0.9, 1.4):
        np.testing.assert_allclose(q(t)[1], (q(t + h)[0] - q(t - h)[0]) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(q(t)[2], (q(t + h)[1] - q(t - h)[1]) / (2 * h), atol=1e-6)


def test_quintic_constant_velocity_stays_linear():
    q = Quintic.through([0.0], [0.2], [0.0], [0.34], [0.2], [0.0], 1.7)
    for t in np.linspace(0, 1.7, 9):
        assert q(t)[0][0] == pytest.approx(0.2 * t, abs=1e-12)
        assert q(t)[1][0] == pytest.approx(0.2, abs=1e-12)


def test_quintic_rejects_bad_duration():
    with pytest.raises(ValueError, match="duration"):
        Quintic.rest_to_rest([0.0], [1.0], 0.0)


def test_quintic_blend_is_eq17():
    for s in (0.0, 0.25, 0.5, 1.0):
        assert quintic_blend(s)[0] == pytest.approx(10 * s**3 - 15 * s**4 + 6 * s**5)
    assert quintic_blend(-1.0) == (0.0, 0.0, 0.0)
    assert quintic_blend(2.0)[0] == 1.0


def test_swing_lifts_travels_lowers_and_lands_still():
    start, end = np.array([0.5, 0.5, 0.03]), np.array([0.8, 0.45, 0.05])
    swing = SwingTrajectory(start, end, 0.06, 1.7)
    p0, v0 = swing(0.0)
    p1, v1 = swing(1.7)
    np.testing.assert_allclose(p0, start, atol=1e-12)
    np.testing.assert_allclose(p1, end, atol=1e-12)
    np.testing.assert_allclose(v0, 0.0, atol=1e-12)
    np.testing.assert_allclose(v1, 0.0, atol=1e-12)
    times = np.linspace(0, 1.7, 1701)
    z = np.array([swing(t)[0][2] for t in times])
    assert z.max() == pytest.approx(0.05 + 0.06, abs=1e-12)  # clears the higher end by the step height
    plateau = (times > SWING_LIFT_FRACTION * 1.7) & (times < (1 - SWING_LIFT_FRACTION) * 1.7)
    np.testing.assert_allclose(z[plateau], 0.11, atol=1e-12)
    # it leaves and lands vertically: no horizontal motion before the foot is off the ground
    early = swing(0.05)[0]
    np.testing.assert_allclose(early[:2], start[:2], atol=1e-12)
    assert early[2] > start[2]


def test_swing_over_its_line_follows_a_slope_up():
    """A swing up a 12 deg slope with its lift over the line start -> end: it lands still on its end, is
    over_line_m above the line while it travels, and never higher than that over the ground under it; the
    box profile rises to the far end's height over its start."""
    slope = np.tan(np.radians(12.0))
    start, end = np.array([0.2, 0.5, 0.1]), np.array([0.7, 0.5, 0.1 + 0.5 * slope])
    swing = SwingTrajectory(start, end, 0.06, 1.4, over_line_m=0.06)
    for t, where in ((0.0, start), (1.4, end)):
        p, v = swing(t)
        np.testing.assert_allclose(p, where, atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
    times = np.linspace(0.0, 1.4, 1401)
    feet = np.array([swing(t)[0] for t in times])
    over = feet[:, 2] - (0.1 + (feet[:, 0] - 0.2) * slope)  # above the slope under the foot
    plateau = (times > SWING_LIFT_FRACTION * 1.4) & (times < (1 - SWING_LIFT_FRACTION) * 1.4)
    np.testing.assert_allclose(over[plateau], 0.06, atol=1e-12)
    assert over.min() >= -1e-12 and over.max() <= 0.06 + 1e-12
    boxed = SwingTrajectory(start, end, 0.06, 1.4)
    assert boxed(0.35)[0][2] - swing(0.35)[0][2] > 0.08  # 3 cm from its start the box is 10 cm higher
    h = 1e-6
    for t in np.linspace(0.01, 1.39, 37):
        numeric = (swing(t + h)[0] - swing(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(swing(t)[1], numeric, atol=1e-6)
    for bad in ({"over_line_m": -0.01}, {"over_line_m": 0.05, "apex_z_m": 0.3}):
        with pytest.raises(ValueError, match="lift over its line"):
            SwingTrajectory(start, end, 0.06, 1.4, **bad)


def test_swing_velocity_is_derivative_of_position():
    swing = SwingTrajectory(np.array([0.0, 0.0, 0.03]), np.array([0.3, 0.1, 0.03]), 0.08, 1.5)
    h = 1e-6
    for t in np.linspace(0.01, 1.49, 37):
        numeric = (swing(t + h)[0] - swing(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(swing(t)[1], numeric, atol=1e-6)
