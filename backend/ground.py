"""The ground of the simulated world: a height grid, turned into what MuJoCo needs.

A :class:`GroundGrid` is a regular grid of heights [m] over the world x-y
plane (cells ``resolution_m`` apart, cell (0, 0) centred at ``origin_xy_m``,
rows along y, columns along x; NaN = unknown). The simulator makes two things
from it (DESIGN.md 7): a MuJoCo **heightfield** for contact (rows along y,
row 0 at -y, data normalised to [0, 1] over [z_base, z_top]) and a **ray-only
triangle mesh** of the same surface for the LIDAR (mj_multiRay on a mesh costs
~0.4 ms per scan against ~17 ms on a heightfield).

Unknown cells become the lowest known height: a hole in the map is not ground
the robot can stand on, and a gap stays a gap. Outside the grid the world is
the flat floor, lowered to the grid's lowest height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_model.mjcf import Ground
from robot_model.rotations import Array

MAX_GRID_CELLS = 1024 * 1024  # a 20 m x 20 m map at 2 cm; MuJoCo compiles it in well under a second
MIN_RELIEF_M = 0.001  # a heightfield needs a positive height range
RAY_MESH_RIPPLE_M = 2e-5


@dataclass(frozen=True)
class GroundGrid:
    """Heights (ny, nx) [m] on a regular grid; NaN marks unknown cells."""

    heights_m: Array
    origin_xy_m: tuple[float, float]
    resolution_m: float

    def __post_init__(self) -> None:
        heights = np.asarray(self.heights_m, dtype=float)
        if heights.ndim != 2 or min(heights.shape) < 2:
            raise ValueError(f"ground heights must be a 2-D grid of at least 2 x 2 cells, got shape {heights.shape}")
        if heights.size > MAX_GRID_CELLS:
            raise ValueError(f"ground grid of {heights.size} cells exceeds the {MAX_GRID_CELLS} cell cap")
        if not np.any(np.isfinite(heights)):
            raise ValueError("ground grid has no known height")
        if np.nanmax(np.abs(heights)) > 100.0:
            raise ValueError("ground heights beyond +-100 m: wrong units or an unlevelled cloud?")
        if not (math.isfinite(self.resolution_m) and 0.001 <= self.resolution_m <= 1.0):
            raise ValueError(f"grid resolution must be in [0.001, 1] m, got {self.resolution_m}")
        if not all(math.isfinite(v) and abs(v) < 1e4 for v in self.origin_xy_m):
            raise ValueError(f"grid origin must be finite (and within 10 km), got {self.origin_xy_m}")
        object.__setattr__(self, "heights_m", heights)

    @property
    def shape(self) -> tuple[int, int]:
        return self.heights_m.shape  # type: ignore[return-value]

    @property
    def filled_m(self) -> Array:
        """Heights with unknown cells at the lowest known height (what the simulator stands on)."""
        h = self.heights_m
        return np.where(np.isfinite(h), h, np.nanmin(h))

    @property
    def centre_xy_m(self) -> Array:
        ny, nx = self.shape
        return np.array(self.origin_xy_m) + 0.5 * self.resolution_m * np.array([nx - 1, ny - 1])

    @property
    def half_extent_xy_m(self) -> Array:
        ny, nx = self.shape
        return 0.5 * self.resolution_m * np.array([nx - 1, ny - 1])

    def height_at(self, xy: Array) -> Array:
        """Bilinear height of the filled surface at points (..., 2) [m]; the floor level outside the grid."""
        xy = np.asarray(xy, dtype=float)
        h = self.filled_m
        ny, nx = self.shape
        u = (xy[..., 0] - self.origin_xy_m[0]) / self.resolution_m
        v = (xy[..., 1] - self.origin_xy_m[1]) / self.resolution_m
        inside = (u >= 0) & (u <= nx - 1) & (v >= 0) & (v <= ny - 1)
        u, v = np.clip(u, 0, nx - 1), np.clip(v, 0, ny - 1)
        c0, r0 = np.minimum(np.floor(u).astype(int), nx - 2), np.minimum(np.floor(v).astype(int), ny - 2)
        fu, fv = u - c0, v - r0
        z = (
            h[r0, c0] * (1 - fu) * (1 - fv)
            + h[r0, c0 + 1] * fu * (1 - fv)
            + h[r0 + 1, c0] * (1 - fu) * fv
            + h[r0 + 1, c0 + 1] * fu * fv
        )
        return np.where(inside, z, self.floor_z_m)

    @property
    def floor_z_m(self) -> float:
        """Height of the floor around the grid: its lowest point, and never above z = 0."""
        return min(0.0, float(np.nanmin(self.heights_m)))

    def hfield(self) -> tuple[Array, tuple[float, float, float, float], Array]:
        """MuJoCo heightfield: data (nrow, ncol) in [0, 1], size (rx, ry, z_top, z_base), geom position (3,).

        Rows run along y with row 0 at -y, columns along x (the grid's own layout); the geom sits at the
        grid centre with its zero level at the lowest height, so data 1 is the highest point.
        """
        h = self.filled_m
        low, high = float(h.min()), float(h.max())
        relief = max(high - low, MIN_RELIEF_M)
        rx, ry = self.half_extent_xy_m
        cx, cy = self.centre_xy_m
        return (h - low) / relief, (float(rx), float(ry), relief, 0.1), np.array([cx, cy, low])

    def mesh(self) -> tuple[Array, Array]:
        """Triangle mesh of the filled surface: vertices (ny * nx, 3) [m] and faces (2 (ny-1)(nx-1), 3)."""
        ny, nx = self.shape
        xs = self.origin_xy_m[0] + self.resolution_m * np.arange(nx)
        ys = self.origin_xy_m[1] + self.resolution_m * np.arange(ny)
        gx, gy = np.meshgrid(xs, ys)
        # MuJoCo's ray-mesh test misses flat patches (their bounding boxes have no thickness): a
        # checkerboard of +-20 um gives every triangle some, far below any LIDAR's noise.
        ripple = RAY_MESH_RIPPLE_M * ((np.arange(ny)[:, None] + np.arange(nx)[None, :]) % 2 * 2 - 1)
        vertices = np.column_stack([gx.ravel(), gy.ravel(), (self.filled_m + ripple).ravel()])
        index = np.arange(ny * nx).reshape(ny, nx)
        a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
        c, d = index[1:, :-1].ravel(), index[1:, 1:].ravel()
        faces = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
        return vertices, faces

    def mjcf(self) -> Ground:
        """What :func:`robot_model.mjcf.add_ground` puts in the world."""
        data, size, pos = self.hfield()
        vertices, faces = self.mesh()
        return Ground(data, size, pos, vertices, faces, self.floor_z_m)


def flat_ground(half_extent_m: float = 25.0) -> Ground:
    """The flat floor's ray mesh only (two triangles at z = 0): the floor plane itself does the contact."""
    r = half_extent_m
    vertices = np.array([[-r, -r, 0.0], [r, -r, 0.0], [r, r, 0.0], [-r, r, 0.0]])
    return Ground(None, None, None, vertices, np.array([[0, 1, 2], [0, 2, 3]]), 0.0)
