"""Sample terrains: known synthetic heightfields, scanned with the simulated LIDAR into point-cloud files.

``python -m backend.perception.samples [--out static/terrains]`` (or ``make
terrains``) writes the bundled terrains and ``index.json``, deterministically
(seeded). Each terrain is 4 m x 3 m (x in [-2, 2], y in [-1.5, 1.5]) with
flat ground at z = 0 for x < -0.4 (the start area: the robot, ~1.1 x 1.4 m
with its legs, starts at x = -1.3 facing +x) and its feature ahead. The
robot "walks" along y = 0 and takes one full spindle sweep every 0.6 m, so
the files look like real scans: scan lines, range noise, occlusion shadows
behind obstacles, a sparse far field, a little dust (flagged as LAS noise
class 7 in the LAS/LAZ files).
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.perception.elevation import ElevationMap
from backend.perception.lidar import LidarConfig, simulate_sweep
from backend.perception.raycast import heightfield_caster
from backend.perception.writers import write_cloud

Array = np.ndarray

EXTENT_XY_M = (-2.0, 2.0, -1.5, 1.5)
TRUTH_RESOLUTION_M = 0.01
STANDING_HEIGHT_M = 0.82  # robot_model REFERENCE: hip plane above the ground
LIDAR_MOUNT_IN_BODY_M = (0.40, 0.0, 0.14)  # robot_model REFERENCE body.lidar_mount_in_body_m
START_POSE_XY_YAW = (-1.3, 0.0, 0.0)
SCAN_X_M = (-1.3, -0.7, -0.1, 0.5, 1.1)
DUST_FRACTION = 0.002
LAS_OFFSET_M = np.array([512_000.0, 4_105_000.0, 231.0])  # a UTM-like position, as survey files have
STAIR_RISE_M, STAIR_RUN_M, STAIR_COUNT = 0.12, 0.30, 4
RAMP_SLOPE_DEG = 12.0
SAMPLES_DATE = datetime.date(2026, 12, 14)


@dataclass(frozen=True)
class TerrainSpec:
    name: str
    filename: str
    description: str
    heights: Callable[[Array, Array, np.random.Generator], Array]


def _bricks(X: Array, Y: Array, rng: np.random.Generator) -> Array:
    h = np.zeros_like(X)
    for _ in range(70):
        cx, cy, yaw = rng.uniform(-0.3, 1.9), rng.uniform(-1.4, 1.4), rng.uniform(0, np.pi)
        height = rng.choice([0.065, 0.1025, rng.uniform(0.02, 0.05)])  # flat, on edge, broken
        c, s = np.cos(yaw), np.sin(yaw)
        u, v = c * (X - cx) + s * (Y - cy), -s * (X - cx) + c * (Y - cy)
        inside = (np.abs(u) <= 0.1075) & (np.abs(v) <= 0.05125)
        h = np.where(inside, np.maximum(h, height), h)
    return h


def _rubble(X: Array, Y: Array, rng: np.random.Generator) -> Array:
    h = np.zeros_like(X)
    for _ in range(450):
        cx, cy = rng.uniform(-0.4, 2.0), rng.uniform(-1.5, 1.5)
        r, top = rng.uniform(0.03, 0.12), rng.uniform(0.01, 0.06)
        d2 = ((X - cx) ** 2 + (Y - cy) ** 2) / r**2
        h = np.maximum(h, np.where(d2 < 1.0, top * np.sqrt(np.clip(1.0 - d2, 0.0, 1.0)), 0.0))
    return np.where(X > -0.4, np.clip(h, 0.0, 0.06), 0.0)


def _stairs(X: Array, Y: Array, rng: np.random.Generator) -> Array:
    steps = np.clip(np.floor(X / STAIR_RUN_M) + 1, 0, STAIR_COUNT)
    return steps * STAIR_RISE_M


def _ramp(X: Array, Y: Array, rng: np.random.Generator) -> Array:
    x0, length = -0.2, 1.0
    return np.clip(X - x0, 0.0, length) * np.tan(np.deg2rad(RAMP_SLOPE_DEG))


def _gap(X: Array, Y: Array, rng: np.random.Generator) -> Array:
    return np.where((X >= 0.30) & (X <= 0.55), -0.5, 0.0)


TERRAINS = (
    TerrainSpec("bricks", "bricks.laz", "brick field: 70 bricks 20-103 mm high, random yaw", _bricks),
    TerrainSpec("rubble", "rubble.pcd", "rubble: 450 stones 10-60 mm high on flat ground", _rubble),
    TerrainSpec("stairs", "stairs.ply", "stairs: 4 steps, 0.12 m rise, 0.30 m run, first riser at x = 0", _stairs),
    TerrainSpec("ramp", "ramp.laz", f"ramp: {RAMP_SLOPE_DEG:g} deg from x = -0.2 to 0.8, then a plateau", _ramp),
    TerrainSpec("gap", "gap.pcd", "gap: a 0.25 m wide, 0.5 m deep trench across the path at x = 0.30", _gap),
)


def truth_map(spec: TerrainSpec, seed: int = 0) -> ElevationMap:
    """The terrain's known heightfield at 1 cm, fully observed."""
    x0, x1, y0, y1 = EXTENT_XY_M
    res = TRUTH_RESOLUTION_M
    xs = x0 + (np.arange(round((x1 - x0) / res)) + 0.5) * res
    ys = y0 + (np.arange(round((y1 - y0) / res)) + 0.5) * res
    X, Y = np.meshgrid(xs, ys)
    h = spec.heights(X, Y, np.random.default_rng(seed))
    return ElevationMap((x0, y0), res, h, np.ones_like(h, dtype=bool))


def scan_poses(truth: ElevationMap) -> list[Array]:
    """Body positions (3,) along y = 0: standing height above the ground under the body."""
    poses = []
    for x in SCAN_X_M:
        under = truth.height_at(np.array([[x + dx, dy] for dx in (-0.3, 0.0, 0.3) for dy in (-0.3, 0.0, 0.3)]))
        poses.append(np.array([x, 0.0, float(np.nanmedian(under)) + STANDING_HEIGHT_M]))
    return poses


def scan_terrain(
    truth: ElevationMap, rng: np.random.Generator, config: LidarConfig | None = None
) -> tuple[Array, Array]:
    """World points (n, 3) of one sweep per scan pose plus dust, and a dust flag (n,) bool."""
    config = config or LidarConfig()
    cast = heightfield_caster(truth)
    clouds = [
        simulate_sweep(
            cast, pos, np.eye(3), LIDAR_MOUNT_IN_BODY_M, config, rng, start_rad=rng.uniform(0, np.pi)
        ).points_w
        for pos in scan_poses(truth)
    ]
    points = np.concatenate(clouds)
    n_dust = int(DUST_FRACTION * len(points))
    x0, x1, y0, y1 = EXTENT_XY_M
    dust = np.column_stack([rng.uniform(x0, x1, n_dust), rng.uniform(y0, y1, n_dust), rng.uniform(0.2, 1.5, n_dust)])
    flags = np.r_[np.zeros(len(points), bool), np.ones(n_dust, bool)]
    return np.concatenate([points, dust]), flags


def make_terrains(out_dir: Path, seed: int = 20261214) -> list[dict]:
    """Write every sample terrain and index.json to ``out_dir``; returns the index entries."""
    from backend.perception.cloud import load_cloud

    out_dir.mkdir(parents=True, exist_ok=True)
    index = []
    for k, spec in enumerate(TERRAINS):
        rng = np.random.default_rng(seed + k)
        points, dust = scan_terrain(truth_map(spec, seed + k), rng)
        path = out_dir / spec.filename
        if path.suffix in (".las", ".laz"):
            classes = np.where(dust, 7, 2).astype(np.uint8)
            write_cloud(points + LAS_OFFSET_M, path, classification=classes, las_date=SAMPLES_DATE)
        else:
            write_cloud(points, path)
        cloud = load_cloud(path)
        start = np.array([*START_POSE_XY_YAW[:2], 0.0])
        if path.suffix in (".las", ".laz"):
            start = start + LAS_OFFSET_M
        start_t = cloud.to_terrain(start)
        index.append(
            {
                "name": spec.name,
                "file": spec.filename,
                "description": spec.description,
                "points": len(points),
                "bytes": path.stat().st_size,
                "start_pose_xy_yaw": [round(float(start_t[0]), 4), round(float(start_t[1]), 4), START_POSE_XY_YAW[2]],
                "travel": "+x",
                "truth_to_terrain_shift_m": [
                    round(float(v), 4)
                    for v in (
                        cloud.to_terrain(np.zeros(3))
                        if path.suffix not in (".las", ".laz")
                        else cloud.to_terrain(LAS_OFFSET_M)
                    )
                ],
            }
        )
        print(f"{spec.filename}: {len(points):,} points, {path.stat().st_size / 1e6:.2f} MB", flush=True)
    (out_dir / "index.json").write_text(json.dumps({"terrains": index}, indent=2) + "\n", encoding="utf-8")
    return index


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="write the bundled sample terrains")
    parser.add_argument("--out", type=Path, default=Path("static/terrains"))
    args = parser.parse_args(argv)
    make_terrains(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
