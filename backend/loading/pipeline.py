"""A point cloud -> the robot's world: overview, region of interest, elevation map, start poses.

:func:`build_world` is the whole pipeline behind ``hexapod terrain``, the backend's terrain loads and the
terrain scenario, in its stages (each reported to ``progress`` as it starts):

1. **parse**: the file's points (:mod:`backend.perception.readers`);
2. **clean**: units, noise classes, levelling only where evident, recentring
   (:func:`backend.perception.cloud.prepare_cloud`); the overview of the whole cloud;
3. **map**: the ROI (the operator's, or the proposals of :func:`backend.perception.roi.roi_centres` in
   turn), its points' statistical outliers dropped, the grid resolution from their density, the
   elevation map with its interpolated and variance layers, the metrics;
4. **poses**: the start-pose search on the surface the simulator will stand on (the caller then builds the
   simulated world: stage ``world``).

A cloud too sparse to carry a foot, or a map without a place to stand, is not an error here: the world
comes back without a ground (``ground`` None) or without poses, and ``no_start_reason`` says why in one
line, so a caller can still show the overview. Unreadable files raise TerrainError.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from backend.perception.cloud import Cloud, CloudConfig, in_box, prepare_cloud, statistical_outliers
from backend.perception.elevation import MapConfig, build_elevation_map, point_spacing_m, resolution_for
from backend.perception.metrics import TerrainMetrics, terrain_metrics
from backend.perception.readers import TerrainError, read_points
from backend.perception.roi import (
    MAX_FOOT_SPACING_M,
    ROI_SIDE_M,
    Overview,
    RoiBox,
    check_roi,
    make_overview,
    roi_around,
    roi_centres,
)
from backend.perception.start_poses import StartPoseFinder, StartPoseSearch
from backend.world.ground import MAX_DRAWN_POINTS, GroundGrid
from robot_model.geometry import REFERENCE, RobotGeometry

STAGES = ("parse", "clean", "map", "poses")
MIN_MAP_POINTS = 16
MAX_ROI_TRIES = 3

Progress = Callable[[str], None]


@dataclass(frozen=True, kw_only=True)
class WorldRequest:
    """What the operator asks of a load: the ROI box (None: chosen), the grid resolution (None: from the
    density), the ROI side when chosen."""

    roi_m: RoiBox | None = None
    resolution_m: float | None = None
    roi_side_m: float = ROI_SIDE_M

    def __post_init__(self) -> None:
        if self.resolution_m is not None and not (0.005 <= self.resolution_m <= 1.0):
            raise TerrainError(f"resolution must be in [0.005, 1] m, got {self.resolution_m}")
        if not (2.0 <= self.roi_side_m <= 40.0):
            raise TerrainError(f"ROI side must be in [2, 40] m, got {self.roi_side_m}")


@dataclass(frozen=True, eq=False)
class TerrainWorld:
    """What a cloud became. ``ground`` is None when no map could be made of the ROI (``no_start_reason``
    says why); ``search`` holds the start poses, best first."""

    source: str
    cloud: Cloud  # the whole cleaned cloud, in the terrain frame
    overview: Overview
    roi_m: RoiBox
    roi_chosen: bool  # True: proposed by the loader; False: the operator's
    ground: GroundGrid | None
    metrics: TerrainMetrics | None
    search: StartPoseSearch
    points_used: int
    spacing_m: float
    notes: tuple[str, ...]
    timing_s: dict[str, float] = field(default_factory=dict)

    @property
    def no_start_reason(self) -> str | None:
        return self.search.reason

    @property
    def best_start(self) -> tuple[float, float, float] | None:
        return self.search.poses[0].xy_yaw if self.search.poses else None


def load_world(
    data: bytes,
    filename: str,
    request: WorldRequest | None = None,
    *,
    geom: RobotGeometry = REFERENCE,
    progress: Progress | None = None,
) -> TerrainWorld:
    """Parse a file's bytes and build its world (module docstring); TerrainError when the file is unusable."""
    report = progress or (lambda stage: None)
    t0 = time.perf_counter()
    report("parse")
    raw = read_points(bytes(data), filename)
    t1 = time.perf_counter()
    report("clean")
    cloud = prepare_cloud(raw, filename, CloudConfig())
    world = build_world(cloud, request or WorldRequest(), geom=geom, progress=report)
    world.timing_s.update({"parse": t1 - t0})
    return world


def build_world(
    cloud: Cloud, request: WorldRequest, *, geom: RobotGeometry = REFERENCE, progress: Progress | None = None
) -> TerrainWorld:
    """The world of a prepared cloud (stages clean to world of the module docstring)."""
    report = progress or (lambda stage: None)
    t0 = time.perf_counter()
    overview = make_overview(cloud.points_m)
    t1 = time.perf_counter()
    report("map")
    if request.roi_m is not None:
        boxes, chosen = [check_roi(request.roi_m, overview)], False
    else:
        boxes = [roi_around(c, request.roi_side_m, overview) for c in roi_centres(overview, request.roi_side_m)]
        boxes, chosen = boxes[:MAX_ROI_TRIES], True
    finder = StartPoseFinder(geom)
    attempt = None
    timing = {"clean": t1 - t0, "map": 0.0, "world": 0.0}
    for box in boxes:
        attempt = _world_in(cloud, overview, box, chosen, request, finder, timing, report)
        if attempt.search.poses:
            break
    assert attempt is not None
    return attempt


def _world_in(cloud, overview, box, chosen, request, finder, timing, report) -> TerrainWorld:
    """The world of one ROI box."""
    t0 = time.perf_counter()
    inside = in_box(cloud.points_m, box)
    points = cloud.points_m[inside]
    notes = list(cloud.notes)
    dropped = 0
    if len(points) > 0:
        keep = statistical_outliers(points)
        dropped = int(len(points) - keep.sum())
        points = points[keep]
    if dropped:
        notes.append(f"{dropped:,} statistical outliers dropped in the ROI")
    spacing = point_spacing_m(points[:, :2]) if len(points) >= 2 else float("inf")

    def world(ground: GroundGrid | None, metrics: TerrainMetrics | None, search: StartPoseSearch) -> TerrainWorld:
        return TerrainWorld(cloud.source, cloud, overview, box, chosen, ground, metrics, search, len(points),
                            spacing, tuple(notes), dict(timing))  # fmt: skip

    def without_ground(reason: str) -> TerrainWorld:
        timing["map"] += time.perf_counter() - t0
        return world(None, None, StartPoseSearch((), reason, 0))

    if len(points) < MIN_MAP_POINTS:
        return without_ground(
            f"no place to stand: the ROI holds {len(points)} points (the cloud's {len(cloud.points_m):,} points "
            f"are {point_spacing_m(cloud.points_m[:, :2]):.3g} m apart on average)"
        )
    if spacing > MAX_FOOT_SPACING_M:
        return without_ground(
            f"no place to stand: the points are {spacing:.3g} m apart here; a foot needs ground measured at "
            f"least every {MAX_FOOT_SPACING_M:g} m"
        )
    side = max(box[1] - box[0], box[3] - box[2])
    config = MapConfig()
    resolution = request.resolution_m or resolution_for(points[:, :2], side, int(config.max_cells_per_side))
    x0, x1, y0, y1 = box
    lo, hi = points[:, :2].min(axis=0), points[:, :2].max(axis=0)
    extent = (max(x0, lo[0]), min(x1, hi[0]), max(y0, lo[1]), min(y1, hi[1]))
    elevation = build_elevation_map(points, MapConfig(resolution_m=resolution), extent_xy_m=extent)
    metrics = terrain_metrics(elevation)
    drawn = (
        points
        if len(points) <= MAX_DRAWN_POINTS
        else points[np.random.default_rng(0).choice(len(points), MAX_DRAWN_POINTS, replace=False)]
    )
    try:
        ground = GroundGrid(elevation, drawn)
    except ValueError as err:
        return without_ground(f"no place to stand: {err}")
    t1 = time.perf_counter()
    report("poses")
    centre = (0.5 * (x0 + x1), 0.5 * (y0 + y1))
    search = finder.find(elevation, metrics.traversability, ground.height_at, centre)
    timing["map"] += t1 - t0
    timing["world"] += time.perf_counter() - t1
    return world(ground, metrics, search)


def world_summary(world: TerrainWorld) -> dict:
    """The JSON-ready figures of a world (``hexapod terrain``'s summary.json and the backend's replies)."""
    cloud, ground = world.cloud, world.ground
    summary: dict = {
        "file": world.source,
        "units": cloud.units,
        "crs": cloud.crs,
        "levelled": cloud.levelled,
        "ground_tilt_deg": float(np.degrees(np.arccos(np.clip(cloud.ground_normal_raw[2], -1.0, 1.0)))),
        "points_read": cloud.n_read,
        "points": len(cloud.points_m),
        "points_used": world.points_used,
        "dropped": cloud.dropped,
        "point_spacing_m": world.spacing_m if np.isfinite(world.spacing_m) else None,
        "overview": world.overview.to_dict(),
        "roi_m": [float(v) for v in world.roi_m],
        "roi_chosen": world.roi_chosen,
        "resolution_m": None if ground is None else ground.resolution_m,
        "interpolated_fraction": None if ground is None else ground.elevation.interpolated_fraction,
        "start_poses": [p.to_dict() for p in world.search.poses],
        "no_start_reason": world.no_start_reason,
        "start_poses_tried": world.search.tried,
        "notes": list(world.notes),
        "timing_s": dict(world.timing_s),
    }
    if ground is not None:
        e = ground.elevation
        summary["grid"] = {
            "nx": e.shape[1],
            "ny": e.shape[0],
            "resolution_m": e.resolution_m,
            "origin_xy_m": list(e.origin_xy_m),
            "observed_fraction": float(e.observed.mean()),
            "unknown_fraction": e.unknown_fraction,
            "notes": list(e.notes),
        }
    return summary
