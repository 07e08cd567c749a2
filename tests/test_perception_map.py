"""Elevation map, MuJoCo terrain data, metrics, terrain ahead and stairs, checked against known geometry."""

from __future__ import annotations

import numpy as np
import pytest

from backend.perception import (
    Binning,
    ElevationMap,
    MapConfig,
    MetricsConfig,
    UnknownFill,
    build_elevation_map,
    detect_stairs,
    fuse_points,
    heightfield_data,
    terrain_ahead,
    terrain_mesh,
    terrain_metrics,
)
from backend.perception.elevation import bin_points, despike, fill_holes
from backend.perception.metrics import summarise


def _surface(x, y):
    """A known smooth terrain: waves and a bump, +-0.15 m."""
    return 0.06 * np.sin(2.0 * x) * np.cos(3.0 * y) + 0.08 * np.exp(-((x - 0.5) ** 2 + (y + 0.2) ** 2) / 0.08)


def _grid_map(h: np.ndarray, res: float = 0.02, origin=(0.0, 0.0)) -> ElevationMap:
    return ElevationMap(origin, res, h, np.isfinite(h))


def _stairs_heights(nx=200, ny=150, res=0.02, rise=0.12, run=0.30, count=4, first=1.0):
    x = (np.arange(nx) + 0.5) * res
    steps = np.clip(np.floor((x - first) / run) + 1, 0, count)
    return np.tile(steps * rise, (ny, 1))


@pytest.mark.parametrize("binning", [Binning.MAX, Binning.PERCENTILE])
def test_perception_map_reconstructs_a_known_heightfield(rng, binning):
    n = 300_000
    xy = rng.uniform([-1.5, -1.0], [1.5, 1.0], (n, 2))
    hole = np.hypot(xy[:, 0] + 0.7, xy[:, 1] - 0.3) < 0.3  # a 0.6 m hole: no points
    xy = xy[~hole]
    z = _surface(xy[:, 0], xy[:, 1]) + rng.normal(0.0, 0.003, len(xy))
    elevation = build_elevation_map(np.column_stack([xy, z]), MapConfig(binning=binning))
    xs, ys = elevation.cell_centres()
    X, Y = np.meshgrid(xs, ys)
    err = elevation.heights - _surface(X, Y)
    away = np.hypot(X + 0.7, Y - 0.3) > 0.3 + 0.1
    rms = np.sqrt(np.nanmean(err[away & elevation.observed] ** 2))
    assert rms < 0.01
    assert np.isnan(elevation.heights[np.hypot(X + 0.7, Y - 0.3) < 0.15]).all()  # the large gap stays unknown
    assert elevation.resolution_m == pytest.approx(0.02)


def test_perception_map_grid_convention_rows_along_y():
    points = np.array([[0.01, 0.01, 1.0], [0.05, 0.01, 2.0], [0.01, 0.05, 3.0], [0.05, 0.05, 4.0]])
    elevation = build_elevation_map(points, MapConfig(resolution_m=0.02, fill_max_gap_m=0.0, despike_threshold_m=1.0))
    assert elevation.origin_xy_m == pytest.approx((0.0, 0.0))
    assert elevation.heights[0, 0] == 1.0 and elevation.heights[0, 2] == 2.0 and elevation.heights[2, 0] == 3.0
    assert elevation.height_at(np.array([0.05, 0.05])) == pytest.approx(4.0)
    assert np.isnan(elevation.height_at(np.array([-1.0, 0.0])))


def test_perception_map_binning_max_and_percentile():
    points = np.array([[0.01, 0.01, z] for z in (0.0, 0.1, 0.2, 0.3, 0.4)])
    shape = (2, 2)
    assert bin_points(points, (0.0, 0.0), 0.02, shape)[0, 0] == pytest.approx(0.4)
    assert bin_points(points, (0.0, 0.0), 0.02, shape, Binning.PERCENTILE, 50.0)[0, 0] == pytest.approx(0.2)
    assert np.isnan(bin_points(points, (0.0, 0.0), 0.02, shape)[1, 1])


def test_perception_map_despike_keeps_corners():
    h = np.zeros((9, 9))
    h[2, 2] = 0.5  # a spike
    h[5:, 5:] = 0.2  # a box whose corner is (5, 5)
    out = despike(h, 0.05)
    assert out[2, 2] == 0.0
    np.testing.assert_array_equal(out[5:, 5:], 0.2)


def test_perception_map_fills_small_holes_only():
    h = np.zeros((40, 40))
    h[5, 5] = np.nan  # one cell
    h[15:35, 15:35] = np.nan  # 0.4 m wide at 2 cm
    out = fill_holes(h, max_gap_cells=5)
    assert out[5, 5] == 0.0
    assert np.isnan(out[25, 25]) and out[15, 15] == 0.0  # the big hole's rim fills, its middle stays unknown


def test_perception_map_size_cap_coarsens():
    points = np.array([[0.0, 0.0, 0.0], [30.0, 10.0, 0.0]])
    elevation = build_elevation_map(points, MapConfig(max_cells_per_side=512))
    assert max(elevation.shape) <= 512 and elevation.resolution_m > 0.05
    assert "coarsened" in elevation.notes[0]


def test_perception_map_fuse_equals_binning_the_union(rng):
    pts = np.column_stack([rng.uniform(0, 2, (20000, 2)), rng.normal(0, 0.01, 20000)])
    config = MapConfig(fill_max_gap_m=0.0, interpolate_spacings=0.0)  # no fill: the binned cells alone
    whole = build_elevation_map(pts, config, extent_xy_m=(0, 2, 0, 2))
    first = build_elevation_map(pts[:10000], config, extent_xy_m=(0, 2, 0, 2))
    before = first.heights.copy()
    fused = fuse_points(first, pts[10000:], config)
    np.testing.assert_allclose(fused.heights, whole.heights, equal_nan=True)
    np.testing.assert_array_equal(first.heights, before)  # the input map is untouched
    assert fused.observed.sum() > first.observed.sum()


def test_perception_map_heightfield_data_for_mujoco():
    ny, nx, res = 30, 40, 0.05
    y = (np.arange(ny) + 0.5) * res
    h = np.tile((0.1 + 0.5 * y)[:, None], (1, nx))  # rising along y
    h[10:14, 20:24] = np.nan
    elevation = _grid_map(h, res, origin=(-1.0, -0.75))
    data = heightfield_data(elevation)
    assert (data.nrow, data.ncol) == (ny, nx)
    assert data.data.dtype == np.float32 and data.data.min() == 0.0 and data.data.max() == 1.0
    assert data.data[0].mean() < data.data[-1].mean()  # row 0 at -y
    assert data.size[:2] == pytest.approx(((nx - 1) * res / 2, (ny - 1) * res / 2))
    assert data.pos_m[:2] == pytest.approx((0.0, 0.0))  # centre of the cell centres
    vertices = data.height_at_vertices()
    known = np.isfinite(h)
    np.testing.assert_allclose(vertices[known], h[known], atol=1e-6)
    assert vertices[~known] == pytest.approx(np.nanmin(h), abs=1e-6)  # LOWEST: a pit to the lowest known height
    nearest = heightfield_data(elevation, UnknownFill.NEAREST).height_at_vertices()
    assert nearest[11, 21] == pytest.approx(h[11, 19], abs=1e-6)  # the nearest known cell, 2 columns away
    value = heightfield_data(elevation, UnknownFill.VALUE, unknown_height_m=-0.3).height_at_vertices()
    assert value[11, 21] == pytest.approx(-0.3, abs=1e-6)
    flat = heightfield_data(_grid_map(np.zeros((5, 5))))
    assert flat.size[2] > 0.0


def test_perception_map_terrain_mesh():
    h = np.zeros((10, 12))
    h[4, 4] = np.nan
    vertices, faces = terrain_mesh(_grid_map(h))
    assert vertices.shape == (120, 3) and faces.shape == (2 * (9 * 11 - 4), 3)
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    assert (np.cross(b - a, c - a)[:, 2] > 0).all()  # CCW seen from +z
    _, all_faces = terrain_mesh(_grid_map(h), drop_unknown=False)
    assert len(all_faces) == 2 * 9 * 11


def test_perception_metrics_plane_slope_is_its_angle():
    res, angle = 0.02, np.deg2rad(12.0)
    x = (np.arange(100) + 0.5) * res
    y = (np.arange(80) + 0.5) * res
    X, Y = np.meshgrid(x, y)
    direction = np.deg2rad(30.0)
    h = np.tan(angle) * (np.cos(direction) * X + np.sin(direction) * Y)
    metrics = terrain_metrics(_grid_map(h, res))
    inner = (slice(15, -15), slice(15, -15))
    np.testing.assert_allclose(metrics.slope_rad[inner], angle, atol=1e-9)
    np.testing.assert_allclose(metrics.roughness_m[inner], 0.0, atol=1e-6)
    assert np.all(metrics.traversability[inner] > 0.5)


def test_perception_metrics_step_height_and_roughness():
    res = 0.02
    h = np.zeros((60, 100))
    h[:, 50:] = 0.10  # a 0.10 m step at x = 1.0 m
    metrics = terrain_metrics(_grid_map(h, res))
    assert metrics.step_m[30, 49] == pytest.approx(0.10) and metrics.step_m[30, 50] == pytest.approx(0.10)
    assert metrics.step_m[30, 20] == 0.0 and metrics.step_m[30, 80] == 0.0
    assert metrics.roughness_m[30, 20] == pytest.approx(0.0, abs=1e-6)
    assert metrics.roughness_m[30, 50] > 0.02  # a plane cannot fit a step
    over = terrain_metrics(_grid_map(np.where(h > 0, 0.2, 0.0), res))
    assert over.traversability[30, 50] == 0.0  # past the 0.15 m critical step
    rng = np.random.default_rng(0)
    rough = terrain_metrics(_grid_map(rng.normal(0.0, 0.01, (60, 100)), res))
    assert np.nanmedian(rough.roughness_m) == pytest.approx(0.01, rel=0.1)


def test_perception_metrics_unknown_cells_are_not_traversable():
    h = np.zeros((60, 100))
    h[20:40, 40:60] = np.nan
    metrics = terrain_metrics(_grid_map(h))
    assert np.isnan(metrics.traversability[30, 50])
    assert np.isfinite(metrics.traversability[5, 5])


def test_perception_terrain_ahead_sees_the_step_in_front_only():
    h = np.zeros((150, 300))  # 6 m x 3 m, origin (-3, -1.5)
    h[:, 200:] = 0.10  # a 0.10 m step at x = 1.0 m
    metrics = terrain_metrics(_grid_map(h, 0.02, origin=(-3.0, -1.5)))
    ahead = terrain_ahead(metrics, (0.2, 0.0, 0.0))  # looks at x in [0.5, 1.5]
    assert ahead.max_step_m == pytest.approx(0.10)
    assert ahead.unknown_fraction == pytest.approx(0.0, abs=0.01)
    behind = terrain_ahead(metrics, (0.2, 0.0, np.pi))
    assert behind.max_step_m == pytest.approx(0.0) and behind.max_slope_rad == pytest.approx(0.0, abs=1e-9)
    off_map = terrain_ahead(metrics, (2.2, 0.0, 0.0))  # half the region lies beyond x = 3
    assert off_map.unknown_fraction == pytest.approx(0.5, abs=0.1)
    side = terrain_ahead(metrics, (0.0, 0.0, np.pi / 2))
    assert side.max_step_m == 0.0


def _whole_map_ahead(metrics, pose, start_m=0.3, length_m=1.0, width_m=1.5):
    """terrain_ahead's figures by the whole map: every cell's centre tested against the rectangle."""
    xs, ys = metrics.elevation.cell_centres()
    X, Y = np.meshgrid(xs - pose[0], ys - pose[1])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    forward, left = c * X + s * Y, -s * X + c * Y
    mask = (forward >= start_m) & (forward <= start_m + length_m) & (np.abs(left) <= width_m / 2.0)
    return summarise(metrics, mask)


def test_perception_terrain_ahead_in_its_window_equals_the_whole_map(rng):
    """The window around the rectangle gives the very figures of testing every cell, for poses all over a rough
    map with holes, across its edges and off it (cells off the map count as unknown: ``cells`` and
    ``unknown_fraction`` are terrain_ahead's own there)."""
    h = np.cumsum(rng.normal(0.0, 0.01, (120, 180)), axis=1)
    h[rng.random(h.shape) < 0.03] = np.nan
    metrics = terrain_metrics(_grid_map(h, 0.03, origin=(-2.0, -1.5)))
    for _ in range(40):
        pose = (rng.uniform(-3.5, 5.0), rng.uniform(-3.0, 3.0), rng.uniform(-np.pi, np.pi))
        fast, whole = terrain_ahead(metrics, pose).__dict__, _whole_map_ahead(metrics, pose).__dict__
        if whole["cells"] == 0:
            assert fast["unknown_fraction"] == 1.0
            continue
        for key in set(whole) - {"cells", "unknown_fraction"}:
            np.testing.assert_equal(fast[key], whole[key], err_msg=f"{key} at {pose}")


def test_perception_stairs_recovers_count_rise_run():
    elevation = _grid_map(_stairs_heights())
    stairs = detect_stairs(elevation)
    assert stairs is not None
    assert stairs.count == 4
    assert stairs.rise_m == pytest.approx(0.12, abs=0.005)
    assert stairs.run_m == pytest.approx(0.30, abs=0.02)
    assert stairs.heading_rad == pytest.approx(0.0)
    assert stairs.first_riser_xy_m[0] == pytest.approx(1.0, abs=0.03)


def test_perception_stairs_along_y_and_noisy(rng):
    h = _stairs_heights(nx=200, ny=150, rise=0.15, run=0.35, count=3, first=0.9)
    h = h.T + rng.normal(0.0, 0.004, (200, 150))  # now rising along y
    stairs = detect_stairs(_grid_map(h))
    assert stairs is not None and stairs.count == 3
    assert stairs.heading_rad == pytest.approx(np.pi / 2)
    assert stairs.rise_m == pytest.approx(0.15, abs=0.01) and stairs.run_m == pytest.approx(0.35, abs=0.03)


def test_perception_stairs_none_on_flat_ramp_or_single_step():
    res = 0.02
    x = (np.arange(200) + 0.5) * res
    assert detect_stairs(_grid_map(np.zeros((100, 200)))) is None
    assert detect_stairs(_grid_map(np.tile(np.clip(x - 1, 0, 2) * 0.2, (100, 1)))) is None
    assert detect_stairs(_grid_map(np.tile(np.where(x > 2, 0.12, 0.0), (100, 1)))) is None


def test_perception_metrics_config_tunables():
    with pytest.raises(ValueError, match="critical_step_m"):
        MetricsConfig(critical_step_m=5.0)
    with pytest.raises(ValueError, match="resolution_m"):
        MapConfig(resolution_m=0.0)
