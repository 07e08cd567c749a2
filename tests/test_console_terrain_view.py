"""The console's terrain view helpers as geometry: a click's ray meets the ground, boxes and arrows, the
operator's typed numbers, one-line messages."""

import math

import numpy as np
import pytest

from console import terrain_view as tv


def _grid(heights: np.ndarray, res: float = 0.1, first=(0.0, 0.0)) -> dict:
    return {"heights": heights, "resolution_m": res, "first_centre_xy_m": first}


def test_terrain_view_ray_meets_the_flat_plane_where_geometry_says():
    origin, direction = np.array([1.0, 2.0, 3.0]), np.array([1.0, 0.0, -1.0])
    np.testing.assert_allclose(tv.ray_ground_point(origin, direction, None, 0.5), [3.5, 2.0, 0.5])
    assert tv.ray_ground_point(origin, np.array([0.0, 0.0, 1.0]), None, 0.0) is None  # looking up


def test_terrain_view_ray_stops_at_a_step_on_the_grid():
    """A 0.5 m step at x >= 1.95 (cell edges) on a 4 x 4 m grid of 0.1 m cells: a ray at 45 deg from
    (0, 2, 1.5) lands on the floor at x = 1.5; a shallower one passes over the floor and lands on the step's
    top at x = 3.4; a nearly level one at 0.4 m meets the step's face."""
    heights = np.zeros((40, 40))
    heights[:, 20:] = 0.5
    grid = _grid(heights)
    hit = tv.ray_ground_point(np.array([0.0, 2.0, 1.5]), np.array([1.0, 0.0, -1.0]), grid, 0.0)
    assert hit[0] == pytest.approx(1.5, abs=0.06) and hit[2] == 0.0
    hit = tv.ray_ground_point(np.array([0.0, 2.0, 2.2]), np.array([1.0, 0.0, -0.5]), grid, 0.0)
    assert hit[0] == pytest.approx(3.4, abs=0.06) and hit[2] == 0.5
    hit = tv.ray_ground_point(np.array([0.0, 2.0, 0.4]), np.array([1.0, 0.0, -0.01]), grid, 0.0)
    assert hit[0] == pytest.approx(1.95, abs=0.06) and hit[2] == 0.5
    unknown = np.full((40, 40), np.nan)  # unknown cells are no ground: the plane below takes the click
    np.testing.assert_allclose(tv.ray_ground_point(np.array([0.0, 2.0, 1.0]), np.array([1.0, 0, -1.0]),
                                                   _grid(unknown), -0.5), [1.5, 2.0, -0.5], atol=1e-9)  # fmt: skip


def test_terrain_view_typed_numbers_and_garbage():
    assert tv.parse_start("1, -2.5, 90") == pytest.approx({"x_m": 1.0, "y_m": -2.5, "yaw_rad": math.pi / 2})
    assert tv.parse_roi("0 10, -5 5") == (0.0, 10.0, -5.0, 5.0)
    for text, words in (("1, 2", "needs 3"), ("a, b, c", "not 3 numbers"), ("1, nan, 2", "finite"), ("", "needs 3")):
        with pytest.raises(ValueError, match=words):
            tv.parse_start(text)
    with pytest.raises(ValueError, match="x0 < x1"):
        tv.parse_roi("5, 1, 0, 1")


def test_terrain_view_boxes_arrows_and_lines():
    segments = tv.roi_segments((0.0, 2.0, -1.0, 1.0), 0.3)
    assert segments.shape == (4, 2, 3) and np.all(segments[..., 2] == 0.3)
    np.testing.assert_allclose(segments[:, 1], np.roll(segments[:, 0], -1, axis=0))
    arrows = tv.pose_arrows([{"x_m": 1.0, "y_m": 2.0, "yaw_rad": math.pi / 2}], 0.1)
    np.testing.assert_allclose(arrows[0], [[1.0, 2.0, 0.1], [1.0, 2.0 + tv.POSE_ARROW_M, 0.1]], atol=1e-12)
    assert tv.pose_arrows([], 0.0).shape == (0, 2, 3)
    assert tv.roi_centred((0.0, 12.0, 0.0, 10.0), 100.0, -5.0) == (94.0, 106.0, -10.0, 0.0)
    assert tv.one_line("first line\nsecond") == "first line"
    cut = tv.one_line("x" * 500, 50)
    assert len(cut) == 50 and cut.endswith("…")
