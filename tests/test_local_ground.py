"""The local ground plane through the footholds: exact planes recovered, degenerate and steep cases, bad input."""

import math

import numpy as np
import pytest

from backend.control.local_ground import MAX_GROUND_SLOPE_DEG, fit_ground_plane
from robot_model.geometry import REFERENCE


def _on_plane(xy: np.ndarray, z0: float, gx: float, gy: float) -> np.ndarray:
    return np.column_stack([xy, z0 + gx * xy[:, 0] + gy * xy[:, 1]])


def test_local_ground_recovers_a_plane_through_the_nominal_footholds():
    feet_xy = REFERENCE.nominal_feet_in_body[:, :2] + [0.3, -0.2]
    gx = math.tan(math.radians(12.0))
    plane = fit_ground_plane(_on_plane(feet_xy, 0.05, gx, -0.04))
    assert plane.gradient == pytest.approx([gx, -0.04], abs=1e-12)
    for p in ([0.0, 0.0], [1.2, -0.7], [-0.5, 0.4]):
        assert plane.height_at(np.array(p)) == pytest.approx(0.05 + gx * p[0] - 0.04 * p[1], abs=1e-12)
    assert math.degrees(plane.slope_rad) == pytest.approx(math.degrees(math.atan(math.hypot(gx, 0.04))))


def test_local_ground_least_squares_residuals_sum_to_zero_on_rubble():
    rng = np.random.default_rng(3)
    pts = _on_plane(REFERENCE.nominal_feet_in_body[:, :2], 0.0, 0.02, 0.01)
    pts[:, 2] += rng.uniform(0.0, 0.06, len(pts))
    plane = fit_ground_plane(pts)
    residuals = pts[:, 2] - np.array([plane.height_at(p) for p in pts])
    assert residuals.sum() == pytest.approx(0.0, abs=1e-12)  # the fit passes through the mean
    assert np.abs(pts[:, :2].T @ residuals).max() < 1e-12  # normal equations: no tilt left in the residuals


def test_local_ground_is_level_for_collinear_or_single_footholds():
    line = np.array([[0.0, 0.0, 0.10], [0.3, 0.0, 0.20], [0.6, 0.0, 0.30]])
    plane = fit_ground_plane(line)
    assert plane.gradient == pytest.approx([0.0, 0.0])
    assert plane.height_at(np.array([5.0, 5.0])) == pytest.approx(0.20)
    assert fit_ground_plane(np.array([[1.0, 2.0, 0.07]])).height_at(np.zeros(2)) == pytest.approx(0.07)


def test_local_ground_caps_the_slope_and_keeps_the_mean():
    feet_xy = REFERENCE.nominal_feet_in_body[:, :2]
    plane = fit_ground_plane(_on_plane(feet_xy, 0.1, 2.0, 0.0))  # 63 deg: a foot on a tall brick, not a slope
    assert math.degrees(plane.slope_rad) == pytest.approx(MAX_GROUND_SLOPE_DEG)
    assert plane.height_at(feet_xy.mean(axis=0)) == pytest.approx(0.1 + 2.0 * feet_xy[:, 0].mean())


@pytest.mark.parametrize(
    "points",
    [np.zeros((0, 3)), np.zeros((4, 2)), np.array([[0.0, 0.0, math.nan]]), np.zeros(3)],
    ids=["empty", "two-columns", "nan", "flat-array"],
)
def test_local_ground_refuses_garbage(points):
    with pytest.raises(ValueError, match="ground points"):
        fit_ground_plane(points)
