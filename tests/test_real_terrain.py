"""Real scans become worlds: the families of data users bring (airborne tiles, tilted ground scans, indoor
rooms), the start-pose search and its geometry, and every file in ../shared/lidar/."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from backend.loading.pipeline import WorldRequest, load_world
from backend.perception.elevation import MapConfig, build_elevation_map, resolution_for
from backend.perception.readers import TerrainError
from backend.perception.start_poses import StartPoseFinder, energy_stability_margin
from backend.perception.writers import cloud_bytes
from backend.world.ground import GroundGrid, NoPlaceToStandError, ground_from_file
from backend.world.sim import SimRobot
from robot_model import REFERENCE

LIDAR_DIR = Path(__file__).resolve().parents[2] / "shared" / "lidar"
REAL_FILES = sorted(p.name for p in LIDAR_DIR.glob("*") if p.suffix != ".md") if LIDAR_DIR.is_dir() else []
needs_lidar = pytest.mark.skipif(not REAL_FILES, reason=f"the real point clouds are not at {LIDAR_DIR}")
# The files whose data can carry a foot: a start pose must be found (README of ../shared/lidar/ and
# docs/performance.md, "Real scans", for why the others cannot).
STANDABLE = {"octomap_scan.xyz"}


def _stands(grid: GroundGrid, poses) -> None:
    """Every pose stands the robot in MuJoCo (the simulator's own IK check raises otherwise)."""
    for pose in poses:
        sim = SimRobot(REFERENCE, ground=grid, start_xy_yaw=pose.xy_yaw)
        assert not sim.read().body_on_ground


def _plane_grid(rng, extent_m, spacing_m, z_fn, jitter=0.3):
    n = int(extent_m / spacing_m)
    u, v = np.meshgrid(np.arange(n) * spacing_m, np.arange(n) * spacing_m)
    xy = np.column_stack([u.ravel(), v.ravel()]) + rng.uniform(-jitter, jitter, (n * n, 2)) * spacing_m
    return np.column_stack([xy, z_fn(xy)])


# --- the families ---------------------------------------------------------------------------------


def test_real_terrain_sparse_airborne_tile_km_wide_gets_a_world_at_its_dense_patch(rng):
    """A 3 x 2 km tile at 0.02 points per square metre (spacing ~7 m: no foot fits) with one surveyed patch of
    50 x 50 m at 4 points per square metre: the ROI lands on the patch, the robot stands there."""
    area = rng.uniform([0, 0], [3000, 2000], (120_000, 2))
    hills = lambda xy: 40.0 * np.sin(xy[:, 0] / 400.0) + 20.0 * np.cos(xy[:, 1] / 300.0)  # noqa: E731
    tile = np.column_stack([area, hills(area)])
    patch_xy = rng.uniform([2100, 700], [2150, 750], (10_000, 2))
    patch = np.column_stack([patch_xy, hills(patch_xy) + rng.normal(0, 0.01, len(patch_xy))])
    offset = np.array([512_000.0, 4_100_000.0, 200.0])  # georeferenced (UTM-like) coordinates
    data = cloud_bytes(np.vstack([tile, patch]) + offset, "tile.laz")
    world = load_world(data, "tile.laz")
    x0, x1, y0, y1 = world.roi_m
    corner_lo = world.cloud.to_terrain(np.array([2100.0, 700.0, 0.0]) + offset)
    corner_hi = world.cloud.to_terrain(np.array([2150.0, 750.0, 0.0]) + offset)
    assert corner_lo[0] <= 0.5 * (x0 + x1) <= corner_hi[0] and corner_lo[1] <= 0.5 * (y0 + y1) <= corner_hi[1]
    assert world.search.poses, world.no_start_reason
    assert 0.15 <= world.ground.resolution_m <= 0.5 and world.ground.elevation.interpolated_fraction > 0.0
    assert not world.cloud.levelled and "georeferenced" in " ".join(world.notes)
    _stands(world.ground, world.search.poses[:2])


def test_real_terrain_sparse_tile_without_dense_ground_says_why_in_one_line(rng):
    area = rng.uniform([0, 0], [3000, 2000], (50_000, 2))
    data = cloud_bytes(np.column_stack([area, 0.01 * area[:, 0]]), "sparse.npy")
    world = load_world(data, "sparse.npy")
    assert world.ground is None and not world.search.poses
    reason = world.no_start_reason
    assert reason.startswith("no place to stand: ") and "apart" in reason and "\n" not in reason
    with pytest.raises(NoPlaceToStandError, match="no place to stand"):
        ground_from_file(data, "sparse.npy")


def test_real_terrain_dense_tilted_ground_scan_is_levelled_and_stood_on(rng):
    """A ground scan in a sensor frame pitched 18 deg (no CRS): levelled, flat again, a pose found."""
    ground = _plane_grid(rng, 8.0, 0.02, lambda xy: rng.normal(0, 0.003, len(xy)))
    box = np.column_stack([rng.uniform(5.0, 5.6, (3000, 2)), np.full(3000, 0.4)])
    angle = math.radians(18.0)
    R = np.array([[math.cos(angle), 0, math.sin(angle)], [0, 1, 0], [-math.sin(angle), 0, math.cos(angle)]])
    scan = np.vstack([ground, box]) @ R.T
    world = load_world(cloud_bytes(scan, "scan.ply"), "scan.ply")
    assert world.cloud.levelled and any(n.startswith("levelled") for n in world.notes)
    tilt = math.degrees(math.acos(world.cloud.ground_normal_raw[2]))
    assert tilt == pytest.approx(18.0, abs=0.3)
    assert world.ground.resolution_m == 0.02
    heights = world.ground.elevation.heights
    assert np.nanpercentile(np.abs(heights), 50) < 0.01  # the floor is level at z = 0
    assert world.search.poses
    _stands(world.ground, world.search.poses[:2])


def _room(rng) -> np.ndarray:
    """A 7 x 6 m room: floor, 2.5 m walls, a table at the origin (top 0.75 m), two cabinets."""
    floor = _plane_grid(rng, 7.0, 0.03, lambda xy: rng.normal(0, 0.002, len(xy))) - [3.5, 3.0, 0.0]
    floor = floor[np.abs(floor[:, 1]) <= 3.0]
    walls = []
    for x, y, dx, dy in ((-3.5, -3.0, 7.0, 0.0), (-3.5, 3.0, 7.0, 0.0), (-3.5, -3.0, 0.0, 6.0), (3.5, -3.0, 0.0, 6.0)):
        t, h = rng.uniform(0, 1, 20_000), rng.uniform(0, 2.5, 20_000)
        walls.append(np.column_stack([x + t * dx, y + t * dy, h]))
    table = np.column_stack([rng.uniform(-0.8, 0.8, 8000), rng.uniform(-0.5, 0.5, 8000), np.full(8000, 0.75)])
    cabinets = [
        np.column_stack([rng.uniform(a, a + 0.6, 4000), rng.uniform(b, b + 1.2, 4000), rng.uniform(0, 1.0, 4000)])
        for a, b in ((2.5, -2.5), (-3.2, 0.5))
    ]
    return np.vstack([floor, *walls, table, *cabinets])


def test_real_terrain_indoor_room_with_furniture_and_no_flat_origin(rng):
    world = load_world(cloud_bytes(_room(rng), "room.xyz"), "room.xyz")
    assert world.search.poses, world.no_start_reason
    assert not world.cloud.levelled  # walls are no floor: the floor stays the floor
    grid = world.ground
    # the origin is under the table: no pose there, and none with a foot or the body on furniture
    for pose in world.search.poses:
        assert not (abs(pose.x_m - grid.elevation.extent_xy_m[0] - 3.5) < 0.9 and abs(pose.y_m) < 0.7)
    _stands(grid, world.search.poses[:3])


def test_real_terrain_finder_finds_the_one_flat_patch(rng):
    """Rough ground (+-0.25 m bumps every 0.2 m) everywhere but one 2.2 x 2.2 m flat patch."""
    xy = rng.uniform(0, 10, (400_000, 2))
    z = 0.25 * np.sin(xy[:, 0] * 15.7) * np.cos(xy[:, 1] * 15.7)
    patch = (np.abs(xy[:, 0] - 7.0) < 1.1) & (np.abs(xy[:, 1] - 3.0) < 1.1)
    z[patch] = 0.0
    world = load_world(cloud_bytes(np.column_stack([xy, z]), "patch.npy"), "patch.npy")
    assert world.search.poses, world.no_start_reason
    centre = world.cloud.to_terrain(np.array([7.0, 3.0, 0.0]))
    for pose in world.search.poses:  # all six feet on the patch
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        feet = np.array([pose.x_m, pose.y_m]) + REFERENCE.nominal_feet_in_body[:, :2] @ np.array([[c, s], [-s, c]])
        assert np.all(np.abs(feet - centre[:2]) < 1.1 + 0.03), feet - centre[:2]
    _stands(world.ground, world.search.poses)


def test_real_terrain_finder_says_why_when_there_is_no_place(rng):
    xy = rng.uniform(0, 8, (300_000, 2))
    z = 0.25 * np.sin(xy[:, 0] * 15.7) * np.cos(xy[:, 1] * 15.7)
    world = load_world(cloud_bytes(np.column_stack([xy, z]), "rough.npy"), "rough.npy")
    assert world.ground is not None and not world.search.poses
    assert world.no_start_reason.startswith("no place to stand: ") and "poses tried" in world.no_start_reason


def test_real_terrain_operator_roi_and_resolution(rng):
    xy = rng.uniform(0, 30, (200_000, 2))
    data = cloud_bytes(np.column_stack([xy, np.zeros(len(xy))]), "flat.npy")
    world = load_world(data, "flat.npy", WorldRequest(roi_m=(-5.0, 1.0, -2.0, 4.0), resolution_m=0.05))
    assert world.roi_m == (-5.0, 1.0, -2.0, 4.0) and not world.roi_chosen
    x0, x1, y0, y1 = world.ground.elevation.extent_xy_m
    assert -5.05 <= x0 and x1 <= 1.05 and -2.05 <= y0 and y1 <= 4.05 and world.ground.resolution_m == 0.05
    for roi, words in (((50.0, 60.0, 0.0, 5.0), "outside the cloud"), ((0.0, 80.0, 0.0, 5.0), "larger than")):
        with pytest.raises(TerrainError, match=words):
            load_world(data, "flat.npy", WorldRequest(roi_m=roi))


# --- the map's layers and the search's geometry ------------------------------------------------------


def test_real_terrain_interpolation_recovers_a_plane_inside_and_never_extrapolates(rng):
    """Points every 0.5 m on z = 0.1 x - 0.05 y, mapped at 0.25 m: the holes between them are interpolated onto
    the plane; past the data's edge nothing is invented."""
    pts = _plane_grid(rng, 10.0, 0.5, lambda xy: 0.1 * xy[:, 0] - 0.05 * xy[:, 1], jitter=0.0)
    elevation = build_elevation_map(pts, MapConfig(resolution_m=0.25), extent_xy_m=(-2.0, 12.0, -2.0, 12.0))
    inner = elevation.interpolated
    assert inner.sum() > 0.5 * elevation.observed.sum()
    xs, ys = elevation.cell_centres()
    X, Y = np.meshgrid(xs, ys)
    truth = 0.1 * X - 0.05 * Y
    interior = inner & (X > 1.0) & (X < 8.5) & (Y > 1.0) & (Y < 8.5)
    assert np.max(np.abs(elevation.heights[interior] - truth[interior])) < 0.01
    far = (X < -1.0) | (Y < -1.0) | (X > 11.0) | (Y > 11.0)
    assert not elevation.known[far].any()
    v = elevation.variance_m2
    assert np.all(v[elevation.observed] > 0) and np.nanmax(v[inner]) > np.nanmax(v[elevation.observed])


def test_real_terrain_resolution_follows_the_density(rng):
    dense = rng.uniform(0, 4, (200_000, 2))  # 12,500 per square metre
    sparse = rng.uniform(0, 40, (6400, 2))  # 4 per square metre
    assert resolution_for(dense, 4.0, 1024) == 0.02
    assert 0.3 <= resolution_for(sparse, 12.0, 1024) <= 0.5


def test_real_terrain_energy_stability_margin_known_cases():
    """A square of side 2 with the COG 1 above its centre: every edge's margin is sqrt(2) - 1; over a lowered edge
    it is |r| - r_z of the COG seen from that edge. The nominal stance on flat ground normalises to 1."""
    square = np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [-1.0, -1.0, 0.0], [-1.0, 1.0, 0.0]])
    cog = np.array([0.0, 0.0, 1.0])
    assert energy_stability_margin(square, cog) == pytest.approx(math.sqrt(2.0) - 1.0)
    lowered = square.copy()
    lowered[2:, 2] = -0.5  # the -x edge 0.5 m lower: the COG stands 1.5 m over it, 1 m in from it
    assert energy_stability_margin(lowered, cog) == pytest.approx(math.hypot(1.0, 1.5) - 1.5)
    finder = StartPoseFinder(REFERENCE)
    feet = REFERENCE.nominal_feet_in_body.copy()
    feet[:, 2] = 0.0
    level_cog = np.array([0.0, 0.0, REFERENCE.body.standing_height_m - finder._cog_drop_m])
    assert energy_stability_margin(feet, level_cog) / finder._nominal_esm == pytest.approx(1.0)


def test_real_terrain_every_pose_found_on_the_bundled_samples_stands(bundled_grids):
    for grid in bundled_grids:
        assert grid.start_poses
        _stands(grid, grid.start_poses)


@pytest.fixture(scope="module")
def bundled_grids():
    root = Path(__file__).resolve().parents[1] / "static" / "terrains"
    return [ground_from_file((root / name).read_bytes(), name) for name in ("rubble.pcd", "stairs.ply")]


# --- the real files -------------------------------------------------------------------------------


def _no_constants(name: str):
    raise AssertionError(f"summary.json holds {name}, which is not JSON")


def _terrain_cli(path: Path, out: Path, *extra: str):
    return subprocess.run(
        [sys.executable, "-m", "backend.cli", "terrain", str(path), "--out", str(out), *extra],
        capture_output=True,
        text=True,
        timeout=120,
    )


@needs_lidar
@pytest.mark.parametrize("name", REAL_FILES)
def test_real_terrain_every_real_file_loads_through_hexapod_terrain(tmp_path, name):
    result = _terrain_cli(LIDAR_DIR / name, tmp_path)
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "summary.json").read_text(), parse_constant=_no_constants)  # strict JSON
    for key in ("points_used", "resolution_m", "roi_m", "interpolated_fraction", "start_poses", "no_start_reason"):
        assert key in summary
    assert len(summary["roi_m"]) == 4
    if name in STANDABLE:
        assert summary["start_poses"] and summary["no_start_reason"] is None
        best = summary["start_poses"][0]
        assert set(best) >= {"x_m", "y_m", "yaw_rad", "score"}
        assert summary["start_poses"] == sorted(summary["start_poses"], key=lambda p: -p["score"])
    else:
        assert summary["no_start_reason"].startswith("no place to stand: ")
        assert summary["no_start_reason"] in result.stdout


@needs_lidar
def test_real_terrain_octomap_scan_poses_stand_in_mujoco():
    grid = ground_from_file((LIDAR_DIR / "octomap_scan.xyz").read_bytes(), "octomap_scan.xyz")
    assert len(grid.start_poses) >= 3
    _stands(grid, grid.start_poses[:3])


@needs_lidar
def test_real_terrain_copc_reads_like_the_laz():
    a = load_world((LIDAR_DIR / "simple.laz").read_bytes(), "simple.laz")
    b = load_world((LIDAR_DIR / "simple.copc.laz").read_bytes(), "simple.copc.laz")
    assert len(a.cloud.points_m) == len(b.cloud.points_m) == 1065
    np.testing.assert_allclose(np.sort(a.cloud.points_m[:, 0]), np.sort(b.cloud.points_m[:, 0]), atol=0.02)


def test_real_terrain_a_filled_cell_is_less_traversable_than_an_observed_one(rng):
    """Flat ground with a 6 cm hole in the points: the filled cells score below the observed ones around them."""
    from backend.perception.metrics import terrain_metrics

    pts = _plane_grid(rng, 4.0, 0.01, lambda xy: np.zeros(len(xy)), jitter=0.0)
    hole = np.hypot(pts[:, 0] - 2.0, pts[:, 1] - 2.0) < 0.06
    elevation = build_elevation_map(pts[~hole], MapConfig(resolution_m=0.02))
    score = terrain_metrics(elevation).traversability
    filled = elevation.interpolated
    assert filled.any()
    near = ~filled & (np.abs(np.arange(score.shape[1])[None, :] * 0.02 - 2.0) < 0.3)
    assert np.nanmax(score[filled]) < np.nanmin(score[near & np.isfinite(score)])


@needs_lidar
def test_real_terrain_walks_the_octomap_scan_from_its_best_start():
    """``hexapod scenario terrain --gait auto --duration 90 --distance 1.5`` from the best start pose: 1.5 m
    along the start heading without a fall (an event says it stopped there), or stopped where the map ends
    ahead."""
    from backend.scenarios.terrain_walk import TerrainWalkSpec, run_terrain_walk

    spec = TerrainWalkSpec(terrain=LIDAR_DIR / "octomap_scan.xyz", duration_s=90.0, distance_m=1.5)
    summary = run_terrain_walk(REFERENCE, spec)
    assert not summary["fell"]
    assert summary["distance_m"] >= 1.5 or summary["reached_far_edge"], summary
    assert summary["events"] and summary["events"][-1]["kind"] == "stopped", summary
    best = ground_from_file((LIDAR_DIR / "octomap_scan.xyz").read_bytes(), "octomap_scan.xyz").start_poses[0]
    assert summary["start_xy_yaw"] == pytest.approx(list(best.xy_yaw))


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("terrain", "x.ply", "--roi", "1,2"), "ROI X0,X1,Y0,Y1 needs 4"),
        (("terrain", "x.ply", "--roi", "5,1,0,1"), "X0 < X1"),
        (("terrain", "x.ply", "--roi", "0,1,nan,2"), "finite"),
        (("terrain", "x.ply", "--resolution", "-1"), "positive"),
        (("scenario", "terrain", "--terrain", "x.ply", "--start", "a,b,c"), "expected a number"),
        (("scenario", "terrain", "--terrain", "x.ply", "--duration", "0"), "duration"),
        (("scenario", "terrain", "--terrain", "x.ply", "--distance", "-1"), "positive"),
    ],
)
def test_real_terrain_cli_refuses_garbage_in_one_line(args, words):
    result = subprocess.run([sys.executable, "-m", "backend.cli", *args], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and words in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()[-1]) < 200


def test_real_terrain_cli_roi_outside_the_cloud_is_one_line(tmp_path, rng):
    path = tmp_path / "flat.npy"
    xy = rng.uniform(0, 10, (20_000, 2))
    path.write_bytes(cloud_bytes(np.column_stack([xy, np.zeros(len(xy))]), "flat.npy"))
    result = _terrain_cli(path, tmp_path / "out", "--roi", "100,110,0,10")
    assert result.returncode == 1 and "outside the cloud" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
