"""Simulated LIDAR and ray casters, scans of known geometry, and maps built from scans of bundled terrains."""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import numpy as np
import pytest

from backend.perception import (
    ElevationMap,
    LidarConfig,
    build_elevation_map,
    fuse_points,
    load_cloud,
    simulate_scan,
    simulate_sweep,
)
from backend.perception.lidar import beam_angles_rad, returns, scan_rays, sensor_pose_w
from backend.perception.mapping import TerrainMapper
from backend.perception.raycast import heightfield_caster, raycast_box, raycast_plane, union
from backend.perception.samples import TERRAINS, scan_terrain, truth_map
from robot_model import REFERENCE

TERRAIN_DIR = Path(__file__).resolve().parents[1] / "static" / "terrains"
MOUNT = REFERENCE.body.lidar_mount_in_body_m
BODY = np.array([0.0, 0.0, REFERENCE.body.standing_height_m])
BOX_MIN, BOX_MAX = np.array([1.0, -0.3, 0.0]), np.array([1.4, 0.3, 0.3])


def _box_distance(points: np.ndarray) -> np.ndarray:
    """Unsigned distance of points (n, 3) to the surface of the box [m]."""
    centre, half = (BOX_MIN + BOX_MAX) / 2, (BOX_MAX - BOX_MIN) / 2
    q = np.abs(points - centre) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return np.abs(outside + inside)


def test_perception_lidar_lms111_beams():
    config = LidarConfig()
    angles = beam_angles_rad(config)
    assert config.n_beams == 541 and len(angles) == 541
    assert np.rad2deg(angles[[0, -1]]) == pytest.approx([-135.0, 135.0])
    assert np.rad2deg(np.diff(angles)) == pytest.approx(np.full(540, 0.5))
    assert config.scans_per_sweep == 180  # 50 Hz scans, 50 deg/s spindle: half a turn in 3.6 s


def test_perception_lidar_spindle_geometry():
    origin, R = sensor_pose_w(BODY, np.eye(3), 0.0, MOUNT)
    np.testing.assert_allclose(origin, BODY + MOUNT)
    np.testing.assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-12)  # beam 0 deg: forward
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1], atol=1e-12)  # beam +90 deg: up (x-z scan plane)
    _, R90 = sensor_pose_w(BODY, np.eye(3), np.pi / 2, MOUNT)
    np.testing.assert_allclose(R90 @ [0, 1, 0], [0, -1, 0], atol=1e-12)  # spindle quarter turn: plane x-y
    origins, directions = scan_rays(BODY, np.eye(3), np.array([0.0, 1.0]), MOUNT, LidarConfig())
    assert origins.shape == directions.shape == (2 * 541, 3)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0)


def test_perception_lidar_noise_and_dropouts(rng):
    config = LidarConfig(range_noise_m=0.012, dropout_prob=0.1, dropout_far_prob=0.0)
    true = np.full(200_000, 5.0)
    measured = returns(true, config, rng)
    assert np.isnan(measured).mean() == pytest.approx(0.1, abs=0.005)
    assert np.nanstd(measured) == pytest.approx(0.012, rel=0.02) and np.nanmean(measured) == pytest.approx(
        5.0, abs=1e-3
    )
    out_of_range = returns(np.array([np.inf, -1.0, 25.0, 0.01, np.nan]), config, rng)
    assert np.isnan(out_of_range).all()  # no hit, mj_multiRay's -1, beyond 20 m, under 5 cm, NaN


def test_perception_lidar_scan_of_a_known_box(rng):
    box = partial(raycast_box, box_min=BOX_MIN, box_max=BOX_MAX)
    scene = union(box, partial(raycast_plane, z_m=0.0))
    config = LidarConfig(dropout_prob=0.0, dropout_far_prob=0.0)
    sweep = simulate_sweep(scene, BODY, np.eye(3), MOUNT, config, rng)
    true = scene(sweep.origins_w, sweep.directions_w, config.max_range_m)
    on_box = np.isfinite(sweep.ranges_m) & (box(sweep.origins_w, sweep.directions_w, config.max_range_m) <= true)
    points = sweep.origins_w[on_box] + sweep.directions_w[on_box] * sweep.ranges_m[on_box, None]
    distance = _box_distance(points)
    assert on_box.sum() > 1000
    assert np.sqrt(np.mean(distance**2)) < 1.1 * config.range_noise_m  # on the faces within the noise
    assert np.max(distance) < 5 * config.range_noise_m
    residual = (sweep.ranges_m - true)[np.isfinite(sweep.ranges_m)]
    assert np.std(residual) == pytest.approx(config.range_noise_m, rel=0.05)
    front = points[np.abs(points[:, 0] - BOX_MIN[0]) < 0.03]  # the face towards the robot
    top = points[np.abs(points[:, 2] - BOX_MAX[2]) < 0.03]
    assert len(front) > 100 and len(top) > 100
    ground = sweep.points_w[np.abs(sweep.points_w[:, 2]) < 0.05]
    shadow = (ground[:, 0] > 1.45) & (ground[:, 0] < 1.8) & (np.abs(ground[:, 1]) < 0.15)
    assert shadow.sum() == 0  # the box occludes the ground behind it


def test_perception_raycast_heightfield_matches_analytic_casters(rng):
    res = 0.005
    x = -2.0 + (np.arange(800) + 0.5) * res
    y = -1.5 + (np.arange(600) + 0.5) * res
    X, Y = np.meshgrid(x, y)
    h = np.where((X >= BOX_MIN[0]) & (X <= BOX_MAX[0]) & (np.abs(Y) <= BOX_MAX[1]), BOX_MAX[2], 0.0)
    elevation = ElevationMap((-2.0, -1.5), res, h, np.ones_like(h, bool))
    origins, directions = scan_rays(BODY, np.eye(3), np.linspace(0, np.pi, 12), MOUNT, LidarConfig())
    got = heightfield_caster(elevation)(origins, directions, 20.0)
    exact = union(partial(raycast_box, box_min=BOX_MIN, box_max=BOX_MAX), partial(raycast_plane, z_m=0.0))
    want = exact(origins, directions, 20.0)
    hits = np.isfinite(got)
    inside = np.isfinite(want)
    p = origins + directions * np.where(inside, want, 0.0)[:, None]
    on_map = inside & (np.abs(p[:, 0]) < 1.99) & (np.abs(p[:, 1]) < 1.49)
    assert hits[on_map].mean() > 0.99
    both = on_map & hits
    err = np.abs(got[both] - want[both])
    assert np.median(err) < 1e-4 and np.percentile(err, 99) < 0.02  # the bilinear surface rounds the box edges
    plane = ElevationMap((-2.0, -1.5), 0.02, 0.3 + 0.1 * np.ones((150, 200)), np.ones((150, 200), bool))
    down = np.array([[0.0, 0.0, -1.0], [0.6, 0.0, -0.8]])
    d = heightfield_caster(plane)(np.tile([0.0, 0.0, 1.0], (2, 1)), down, 20.0)
    np.testing.assert_allclose(d, [0.6, 0.75], atol=1e-5)
    assert np.isinf(heightfield_caster(plane)(np.array([[0.0, 0, 1]]), np.array([[0.0, 0, 1]]), 20.0)[0])


def test_perception_lidar_single_scan_on_terrain(rng):
    truth = truth_map(TERRAINS[2])  # stairs
    scan = simulate_scan(
        heightfield_caster(truth), BODY + np.array([-1.3, 0.0, 0.0]), np.eye(3), 0.0, MOUNT, LidarConfig(), rng
    )
    assert scan.ranges_m.shape == (541,)
    assert 100 < len(scan.points_w) < 541
    err = scan.points_w[:, 2] - truth.height_at(scan.points_w[:, :2])
    assert np.nanmedian(np.abs(err)) < 0.01  # (points on the risers sit off the tread heights)
    levels = np.round(scan.points_w[:, 2] / 0.12)
    assert set(range(5)) <= set(levels[np.abs(scan.points_w[:, 2] - 0.12 * levels) < 0.02].astype(int))


def test_perception_lidar_map_from_scans_matches_the_loaded_map(rng):
    index = {t["name"]: t for t in json.loads((TERRAIN_DIR / "index.json").read_text())["terrains"]}
    entry = index["bricks"]
    loaded = build_elevation_map(load_cloud(TERRAIN_DIR / entry["file"]).points_m)
    cast = heightfield_caster(loaded)
    scanned = ElevationMap(
        loaded.origin_xy_m, loaded.resolution_m, np.full(loaded.shape, np.nan), np.zeros(loaded.shape)
    )
    x0, y0, _ = entry["start_pose_xy_yaw"]
    for dx in (0.0, 0.8, 1.6):  # the robot walks in and sweeps three times
        body = np.array([x0 + dx, y0, REFERENCE.body.standing_height_m])
        sweep = simulate_sweep(cast, body, np.eye(3), MOUNT, LidarConfig(), rng, start_rad=rng.uniform(0, np.pi))
        scanned = fuse_points(scanned, sweep.points_w)
    both = scanned.observed & loaded.observed
    rms = np.sqrt(np.mean((scanned.heights - loaded.heights)[both] ** 2))
    assert both.mean() > 0.5
    assert rms < 0.02


def test_perception_samples_are_deterministic_and_look_like_scans():
    spec = TERRAINS[0]
    a, flags = scan_terrain(truth_map(spec, 3), np.random.default_rng(5), LidarConfig(spindle_rate_deg_s=360.0))
    b, _ = scan_terrain(truth_map(spec, 3), np.random.default_rng(5), LidarConfig(spindle_rate_deg_s=360.0))
    np.testing.assert_array_equal(a, b)
    assert flags.sum() > 0 and not flags[: len(a) - flags.sum()].any()  # dust, flagged, at the end


@pytest.mark.parametrize(
    "entry", json.loads((TERRAIN_DIR / "index.json").read_text())["terrains"], ids=lambda e: e["name"]
)
def test_perception_bundled_terrains_load_level_and_map(entry):
    path = TERRAIN_DIR / entry["file"]
    assert path.stat().st_size < 3_000_000
    cloud = load_cloud(path)
    assert np.degrees(np.arccos(cloud.ground_normal_raw[2])) < 1.0  # scanned level: levelling changes little
    elevation = build_elevation_map(cloud.points_m)
    assert elevation.shape == (152, 202) or abs(elevation.shape[1] - 202) <= 2
    assert elevation.observed.mean() > 0.8
    x, y, _ = entry["start_pose_xy_yaw"]
    start = elevation.height_at(np.array([[x + dx, y + dy] for dx in (-0.5, 0, 0.5) for dy in (-0.6, 0, 0.6)]))
    assert np.all(np.abs(start) < 0.03)  # flat ground at the start pose


def test_perception_bundled_terrains_total_size():
    files = [p for p in TERRAIN_DIR.iterdir() if p.suffix != ".json"]
    assert {p.suffix for p in files} >= {".ply", ".pcd", ".laz"}
    assert sum(p.stat().st_size for p in files) < 10_000_000


def test_perception_mapper_maps_what_the_robot_walks_into(rng):
    truth = truth_map(TERRAINS[2])  # stairs: first riser at x = 0
    cast = heightfield_caster(truth)
    mapper = TerrainMapper((-2.0, 2.0, -1.5, 1.5), max_pending_points=5000)
    assert mapper.ahead((-1.3, 0.0, 0.0)).unknown_fraction == 1.0  # nothing seen yet
    config = LidarConfig()
    body = np.array([-1.3, 0.0, REFERENCE.body.standing_height_m])
    for k, phi in enumerate(np.linspace(0.0, np.pi, 30, endpoint=False)):  # a sweep at 6 deg steps, scan by scan
        mapper.update(simulate_scan(cast, body, np.eye(3), phi, MOUNT, config, rng).points_w)
        if k == 15:
            first = mapper.map
    final = mapper.map
    assert final.observed.sum() > first.observed.sum() > 0
    assert not first.heights.flags.writeable  # the published maps are immutable snapshots
    ahead = mapper.ahead((-0.6, 0.0, 0.0))  # the first risers lie 0.3-1.3 m ahead
    assert ahead.unknown_fraction < 0.5
    assert 0.10 < ahead.max_step_m < 0.20  # a 0.12 m riser, seen through 12 mm range noise
    assert mapper.metrics is mapper.metrics  # cached until new points arrive
