"""The ground of the simulated world: a height grid, turned into what MuJoCo needs.

A :class:`GroundGrid` wraps a perception elevation map (heights at cell
centres, rows along y, columns along x; NaN = unknown) and checks it is a
world the simulator can build. The simulator makes two things from it
(DESIGN.md 7, data from :mod:`backend.perception.mujoco_terrain`): a MuJoCo **heightfield** for contact (rows along y,
row 0 at -y, data normalised to [0, 1] over [z_base, z_top]) and a **ray-only
triangle mesh** of the same surface for the LIDAR (mj_multiRay on a mesh costs
~0.4 ms per scan against ~17 ms on a heightfield).

Unknown cells become the lowest known height: a hole in the map is not ground
the robot can stand on, and a gap stays a gap. Outside the grid the world is
the flat floor, lowered to the grid's lowest height.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from backend.perception import ElevationMap, UnknownFill, heightfield_data
from backend.perception.mujoco_terrain import filled_heights, terrain_mesh
from backend.perception.start_poses import StartPose
from robot_model.mjcf import Ground
from robot_model.rotations import Array

MAX_HEIGHT_M = 10_000.0
MAX_RELIEF_M = 300.0  # within one world
MAX_GRID_CELLS = 1024 * 1024  # a 20 m x 20 m map at 2 cm; MuJoCo compiles it in well under a second
MIN_RELIEF_M = 0.001  # a heightfield needs a positive height range
RAY_MESH_RIPPLE_M = 2e-5
MAX_DRAWN_POINTS = 50_000  # of the raw cloud kept for the console (0.6 MB as float32)
START_FROM_EDGE_M = 0.7  # the body's half length and the front legs' reach, plus a margin


@dataclass(frozen=True)
class GroundGrid:
    """The ground: an elevation map (heights at cell centres, NaN unknown) the simulator stands on."""

    elevation: ElevationMap
    points_m: Array | None = None  # the raw cloud it came from (subsampled), for drawing
    start_poses: tuple[StartPose, ...] = ()  # where the robot can stand, best first (from the start-pose search)
    info: dict[str, Any] = field(default_factory=dict)  # the load's summary (terrain_world.world_summary)
    overview_points_m: Array | None = None  # a thinning of the whole cloud (k, 3) [m], for the overview

    def __post_init__(self) -> None:
        heights = self.elevation.heights
        if heights.size > MAX_GRID_CELLS:
            raise ValueError(f"ground grid of {heights.size} cells exceeds the {MAX_GRID_CELLS} cell cap")
        if not np.any(np.isfinite(heights)):
            raise ValueError("ground grid has no known height")
        if np.nanmax(np.abs(heights)) > MAX_HEIGHT_M or np.nanmax(heights) - np.nanmin(heights) > MAX_RELIEF_M:
            raise ValueError(
                f"ground heights beyond +-{MAX_HEIGHT_M:g} m or a relief over {MAX_RELIEF_M:g} m: wrong units?"
            )
        if not (math.isfinite(self.elevation.resolution_m) and 0.001 <= self.elevation.resolution_m <= 1.0):
            raise ValueError(f"grid resolution must be in [0.001, 1] m, got {self.elevation.resolution_m}")
        if not all(math.isfinite(v) and abs(v) < 1e4 for v in self.elevation.origin_xy_m):
            raise ValueError(f"grid origin must be finite (and within 10 km), got {self.elevation.origin_xy_m}")

    @classmethod
    def from_heights(cls, heights_m: Array, first_centre_xy_m: tuple[float, float], resolution_m: float) -> GroundGrid:
        """From heights (ny, nx) [m] whose cell (0, 0) is centred at ``first_centre_xy_m``."""
        heights = np.asarray(heights_m, dtype=float)
        if heights.ndim != 2 or min(heights.shape) < 2:
            raise ValueError(f"ground heights must be a 2-D grid of at least 2 x 2 cells, got shape {heights.shape}")
        if not (math.isfinite(resolution_m) and resolution_m > 0.0):
            raise ValueError(f"grid resolution must be in [0.001, 1] m, got {resolution_m}")
        corner = (first_centre_xy_m[0] - 0.5 * resolution_m, first_centre_xy_m[1] - 0.5 * resolution_m)
        return cls(ElevationMap(corner, resolution_m, heights, np.isfinite(heights)))

    @property
    def shape(self) -> tuple[int, int]:
        return self.elevation.shape

    @property
    def resolution_m(self) -> float:
        return self.elevation.resolution_m

    @property
    def heights_m(self) -> Array:
        return self.elevation.heights

    @property
    def first_centre_xy_m(self) -> Array:
        """Centre of cell (0, 0) [m]."""
        return np.array(self.elevation.origin_xy_m) + 0.5 * self.resolution_m

    @cached_property
    def filled_m(self) -> Array:
        """Heights with unknown cells at the lowest known height (what the simulator stands on)."""
        return filled_heights(self.elevation, UnknownFill.LOWEST)

    def height_at(self, xy: Array) -> Array:
        """Bilinear height of the filled surface at points (..., 2) [m]; the floor level outside the grid."""
        xy = np.asarray(xy, dtype=float)
        h = self.filled_m
        ny, nx = self.shape
        x0, y0 = self.first_centre_xy_m
        u = (xy[..., 0] - x0) / self.resolution_m
        v = (xy[..., 1] - y0) / self.resolution_m
        inside = (u >= 0) & (u <= nx - 1) & (v >= 0) & (v <= ny - 1)
        u, v = np.clip(u, 0, nx - 1), np.clip(v, 0, ny - 1)
        c0, r0 = np.minimum(np.floor(u).astype(int), nx - 2), np.minimum(np.floor(v).astype(int), ny - 2)
        fu, fv = u - c0, v - r0
        z = (h[r0, c0] * (1 - fu) + h[r0, c0 + 1] * fu) * (1 - fv) + (
            h[r0 + 1, c0] * (1 - fu) + h[r0 + 1, c0 + 1] * fu
        ) * fv
        return np.where(inside, z, self.floor_z_m)

    @property
    def default_start_xy_yaw(self) -> tuple[float, float, float]:
        """Where a robot starts on this terrain unless told: the best start pose found, else at its -x edge,
        mid-width, facing +x."""
        if self.start_poses:
            return self.start_poses[0].xy_yaw
        x_min, _, y_min, y_max = self.elevation.extent_xy_m
        return x_min + START_FROM_EDGE_M, 0.5 * (y_min + y_max), 0.0

    @property
    def floor_z_m(self) -> float:
        """Height of the floor around the grid: its lowest point, and never above z = 0."""
        return min(0.0, float(np.nanmin(self.heights_m)))

    def mjcf(self) -> Ground:
        """What :func:`robot_model.mjcf.add_ground` puts in the world: the heightfield and the ray mesh.

        MuJoCo's ray-mesh test misses perfectly flat patches (their bounding boxes have no thickness),
        so the ray mesh carries a checkerboard ripple of +-20 um, far below any LIDAR's noise.
        """
        hfield = heightfield_data(self.elevation, UnknownFill.LOWEST)
        vertices, faces = terrain_mesh(self.elevation, drop_unknown=False, unknown=UnknownFill.LOWEST)
        ny, nx = self.shape
        ripple = RAY_MESH_RIPPLE_M * ((np.arange(ny)[:, None] + np.arange(nx)[None, :]) % 2 * 2 - 1)
        vertices = vertices + np.column_stack([np.zeros((ny * nx, 2)), ripple.ravel()])
        return Ground(hfield.data, hfield.size, np.array(hfield.pos_m), vertices, faces, self.floor_z_m)


def flat_ground(half_extent_m: float = 25.0) -> Ground:
    """The flat floor's ray mesh only (two triangles at z = 0): the floor plane itself does the contact."""
    r = half_extent_m
    vertices = np.array([[-r, -r, 0.0], [r, -r, 0.0], [r, r, 0.0], [-r, r, 0.0]])
    return Ground(None, None, None, vertices, np.array([[0, 1, 2], [0, 2, 3]]), 0.0)


class NoPlaceToStandError(ValueError):
    """A cloud that loads but gives the robot nowhere to stand: the one-line reason, and the load's summary
    with the overview's points (k, 3) [m] to show."""

    def __init__(self, reason: str, info: dict[str, Any], overview_points_m: Array) -> None:
        super().__init__(reason, info, overview_points_m)
        self.reason, self.info, self.overview_points_m = reason, info, overview_points_m

    def __str__(self) -> str:
        return self.reason


def ground_from_file(
    data: bytes,
    filename: str,
    roi_m: tuple[float, float, float, float] | None = None,
    resolution_m: float | None = None,
    progress: Callable[[str], None] | None = None,
) -> GroundGrid:
    """The ground a point-cloud file describes (any format perception reads), with its start poses, for the
    ROI asked (default: chosen); NoPlaceToStandError when the robot cannot stand anywhere on it, ValueError
    (TerrainError) saying why when the file is unusable. ``progress(stage)`` hears each stage as it starts
    (``backend.loading.pipeline.STAGES``)."""
    from backend.loading.pipeline import WorldRequest, load_world, world_summary

    world = load_world(data, filename, WorldRequest(roi_m=roi_m, resolution_m=resolution_m), progress=progress)
    info = world_summary(world)
    if world.ground is None or not world.search.poses:
        raise NoPlaceToStandError(f"{filename}: {world.no_start_reason}", info, world.overview.points_m)
    return GroundGrid(world.ground.elevation, world.ground.points_m, world.search.poses, info, world.overview.points_m)
