"""Elevation map: a 2.5-D grid of terrain heights, built from a point cloud.

Grid convention (the same as MuJoCo's heightfield, DESIGN.md 7): ``heights``
is (ny, nx), rows run along y with row 0 at the lowest y, columns along x.
Cell (i, j) covers ``origin_xy_m + ([j, j+1], [i, i+1]) * resolution_m`` and
its centre is ``origin_xy_m + (j + 0.5, i + 0.5) * resolution_m``.

Pipeline (:func:`build_elevation_map`): bin the points per cell (max, or a
percentile of the z in the cell), despike (a cell more than
``despike_threshold_m`` above or below all eight neighbours takes their
median), fill holes no farther than ``fill_max_gap_m`` from an observed cell
with the nearest observed height. Larger gaps stay **unknown** (NaN): metrics
treat them as not traversable and count them in ``unknown_fraction``;
:mod:`backend.perception.mujoco_terrain` fills them for contact as documented
there. Grids are capped at ``max_cells_per_side`` cells per side: a larger
extent coarsens the resolution (and says so in ``notes``).

Maps are immutable (the arrays are read-only): fusing new points or loading a
new file makes a new map and never changes one in use.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from backend.params import tunable, validate
from backend.perception.readers import TerrainError

Array = np.ndarray


class Binning(enum.Enum):
    MAX = "max"
    PERCENTILE = "percentile"


@dataclass(frozen=True, kw_only=True)
class MapConfig:
    """Elevation-map tunables."""

    resolution_m: float = tunable(0.02, 0.005, 0.5, 0.005, "m")
    binning: Binning = Binning.MAX
    percentile: float = tunable(90.0, 50.0, 100.0, 1.0, "%")
    despike_threshold_m: float = tunable(0.05, 0.005, 1.0, 0.005, "m")
    fill_max_gap_m: float = tunable(0.10, 0.0, 1.0, 0.01, "m")
    max_cells_per_side: float = tunable(1024, 64, 4096, 64, "cells")  # MuJoCo: 401^2 costs ~0.4 ms to rewrite

    def __post_init__(self) -> None:
        validate(self)
        if not isinstance(self.binning, Binning):
            raise ValueError(f"binning must be a Binning, got {self.binning!r}")


def _readonly(a: Array) -> Array:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class ElevationMap:
    """Heights on a regular grid, NaN = unknown.

    ``origin_xy_m`` (x, y) of the outer corner of cell (0, 0) [m];
    ``resolution_m`` cell edge [m]; ``heights`` (ny, nx) [m] float64, rows
    along y; ``observed`` (ny, nx) bool: the cell held points (False for filled
    and unknown cells).
    """

    origin_xy_m: tuple[float, float]
    resolution_m: float
    heights: Array
    observed: Array
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin_xy_m", (float(self.origin_xy_m[0]), float(self.origin_xy_m[1])))
        object.__setattr__(self, "heights", _readonly(np.asarray(self.heights, dtype=np.float64)))
        object.__setattr__(self, "observed", _readonly(np.asarray(self.observed, dtype=bool)))
        if self.heights.ndim != 2 or self.heights.shape != self.observed.shape or min(self.heights.shape) < 2:
            raise ValueError(
                f"heights and observed must be the same (ny, nx) with ny, nx >= 2, got {self.heights.shape}"
            )
        if not self.resolution_m > 0.0:
            raise ValueError("resolution_m must be positive")

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx)."""
        return self.heights.shape

    @property
    def known(self) -> Array:
        """(ny, nx) bool: observed or filled."""
        return np.isfinite(self.heights)

    @property
    def unknown_fraction(self) -> float:
        return float(1.0 - self.known.mean())

    @property
    def extent_xy_m(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the grid's outer edges [m]."""
        ny, nx = self.shape
        x0, y0 = self.origin_xy_m
        return x0, x0 + nx * self.resolution_m, y0, y0 + ny * self.resolution_m

    def cell_centres(self) -> tuple[Array, Array]:
        """Cell-centre coordinates: x (nx,), y (ny,) [m]."""
        ny, nx = self.shape
        x0, y0 = self.origin_xy_m
        return x0 + (np.arange(nx) + 0.5) * self.resolution_m, y0 + (np.arange(ny) + 0.5) * self.resolution_m

    def cell_of(self, xy: Array) -> tuple[Array, Array, Array]:
        """Row i, column j (int arrays) of the cells holding points xy (..., 2), and an inside mask."""
        xy = np.asarray(xy, dtype=np.float64)
        j = np.floor((xy[..., 0] - self.origin_xy_m[0]) / self.resolution_m).astype(np.int64)
        i = np.floor((xy[..., 1] - self.origin_xy_m[1]) / self.resolution_m).astype(np.int64)
        ny, nx = self.shape
        inside = (i >= 0) & (i < ny) & (j >= 0) & (j < nx)
        return np.clip(i, 0, ny - 1), np.clip(j, 0, nx - 1), inside

    def height_at(self, xy: Array, *, interpolate: bool = True) -> Array:
        """Terrain height at points xy (..., 2) [m]; NaN outside the map or over unknown cells.

        Bilinear between cell centres where the four cells are known, else the
        value of the cell holding the point.
        """
        xy = np.asarray(xy, dtype=np.float64)
        i, j, inside = self.cell_of(xy)
        nearest = np.where(inside, self.heights[i, j], np.nan)
        if not interpolate:
            return nearest
        ny, nx = self.shape
        u = (xy[..., 0] - self.origin_xy_m[0]) / self.resolution_m - 0.5
        v = (xy[..., 1] - self.origin_xy_m[1]) / self.resolution_m - 0.5
        j0 = np.clip(np.floor(u).astype(np.int64), 0, nx - 2)
        i0 = np.clip(np.floor(v).astype(np.int64), 0, ny - 2)
        fu, fv = np.clip(u - j0, 0.0, 1.0), np.clip(v - i0, 0.0, 1.0)
        h = self.heights
        bilinear = (h[i0, j0] * (1 - fu) + h[i0, j0 + 1] * fu) * (1 - fv) + (
            h[i0 + 1, j0] * (1 - fu) + h[i0 + 1, j0 + 1] * fu
        ) * fv
        return np.where(np.isfinite(bilinear) & inside, bilinear, nearest)


def grid_for(
    points_xy: Array, resolution_m: float, max_cells_per_side: int
) -> tuple[tuple[float, float], float, tuple[int, int], tuple[str, ...]]:
    """Origin, resolution, (ny, nx) of a grid covering points (n, 2); coarser when over the cap."""
    # Per column: an axis-0 reduction over a strided (n, 2) view is ~10x slower.
    lo = np.array([points_xy[:, 0].min(), points_xy[:, 1].min()])
    hi = np.array([points_xy[:, 0].max(), points_xy[:, 1].max()])
    notes: tuple[str, ...] = ()
    span = float(np.max(hi - lo))
    needed = span / resolution_m + 1
    if needed > max_cells_per_side:
        coarse = span / (max_cells_per_side - 1)
        notes = (
            f"resolution coarsened from {resolution_m:g} m to {coarse:.4g} m (cap {max_cells_per_side} cells/side)",
        )
        resolution_m = coarse
    origin = (lo // resolution_m) * resolution_m
    shape = np.floor((hi - origin) / resolution_m).astype(int) + 1
    shape = np.maximum(shape, 2)
    return (float(origin[0]), float(origin[1])), float(resolution_m), (int(shape[1]), int(shape[0])), notes


def bin_points(
    points: Array,
    origin_xy_m: tuple[float, float],
    resolution_m: float,
    shape: tuple[int, int],
    binning: Binning = Binning.MAX,
    percentile: float = 90.0,
) -> Array:
    """Per-cell max (or percentile) of z of the points (n, 3) falling in the grid; NaN where empty. (ny, nx)."""
    ny, nx = shape
    u = (points[:, 0] - origin_xy_m[0]) * (1.0 / resolution_m)
    v = (points[:, 1] - origin_xy_m[1]) * (1.0 / resolution_m)
    inside = (u >= 0.0) & (u < nx) & (v >= 0.0) & (v < ny)
    z = points[:, 2]
    if not inside.all():
        u, v, z = u[inside], v[inside], z[inside]
    index = np.int32 if ny * nx < 2**31 else np.int64
    cell = v.astype(index) * index(nx) + u.astype(index)  # truncation is floor: u, v >= 0 here
    out = np.full(ny * nx, -np.inf)
    if binning is Binning.MAX:
        np.maximum.at(out, cell, z)
    else:
        order = np.lexsort((z, cell))
        cell, z = cell[order], z[order]
        starts = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
        counts = np.diff(np.r_[starts, len(cell)])
        pick = starts + np.floor((percentile / 100.0) * (counts - 1) + 0.5).astype(np.int64)
        out[cell[starts]] = z[pick]
    out[~np.isfinite(out)] = np.nan
    return out.reshape(ny, nx)


_RING = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], dtype=bool)


def despike(heights: Array, threshold_m: float) -> Array:
    """Replace cells more than ``threshold_m`` above the max (or below the min) of their 8 known neighbours.

    The replacement is the median of the known neighbours. Edges and corners of
    real objects survive (they have neighbours at their own height). (ny, nx).
    """
    h = heights.copy()
    known = np.isfinite(h)
    hi = ndimage.maximum_filter(np.where(known, h, -np.inf), footprint=_RING, mode="constant", cval=-np.inf)
    lo = ndimage.minimum_filter(np.where(known, h, np.inf), footprint=_RING, mode="constant", cval=np.inf)
    spikes = known & np.isfinite(hi) & ((h > hi + threshold_m) | (h < lo - threshold_m))
    if spikes.any():
        ii, jj = np.nonzero(spikes)
        padded = np.pad(np.where(known, h, np.nan), 1, constant_values=np.nan)
        windows = np.stack([padded[ii + di, jj + dj] for di in range(3) for dj in range(3) if (di, dj) != (1, 1)])
        h[ii, jj] = np.nanmedian(windows, axis=0)
    return h


def fill_holes(heights: Array, max_gap_cells: float) -> Array:
    """Unknown cells within ``max_gap_cells`` of a known cell take the nearest known height; others stay NaN."""
    known = np.isfinite(heights)
    if known.all() or not known.any() or max_gap_cells <= 0:
        return heights.copy()
    distance, (ii, jj) = ndimage.distance_transform_edt(~known, return_indices=True)
    out = heights[ii, jj]
    out[distance > max_gap_cells] = np.nan
    return out


def finish_map(raw: Array, origin_xy_m, resolution_m: float, config: MapConfig, notes=()) -> ElevationMap:
    """Despike and fill a binned (ny, nx) grid (NaN = empty) into an ElevationMap."""
    observed = np.isfinite(raw)
    heights = despike(raw, config.despike_threshold_m)
    heights = fill_holes(heights, config.fill_max_gap_m / resolution_m)
    return ElevationMap(origin_xy_m, resolution_m, heights, observed, tuple(notes))


def build_elevation_map(
    points: Array, config: MapConfig | None = None, *, extent_xy_m: tuple[float, float, float, float] | None = None
) -> ElevationMap:
    """Elevation map of a cloud (n, 3) [m] (terrain frame); ``extent_xy_m`` fixes the grid, else the points' bounds."""
    config = config or MapConfig()
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise TerrainError(f"elevation map needs (n, 3) points, got shape {points.shape}")
    if extent_xy_m is None:
        corners = points[:, :2]
    else:
        x0, x1, y0, y1 = extent_xy_m
        corners = np.array([[x0, y0], [x1 - 1e-9, y1 - 1e-9]])
    origin, res, shape, notes = grid_for(corners, config.resolution_m, int(config.max_cells_per_side))
    raw = bin_points(points, origin, res, shape, config.binning, config.percentile)
    if not np.isfinite(raw).any():
        raise TerrainError("elevation map: no point falls inside the grid")
    return finish_map(raw, origin, res, config, notes)


def empty_map(extent_xy_m: tuple[float, float, float, float], resolution_m: float = 0.02) -> ElevationMap:
    """An all-unknown map covering ``extent_xy_m`` (x_min, x_max, y_min, y_max), to fuse scans into."""
    x0, x1, y0, y1 = extent_xy_m
    nx, ny = max(2, round((x1 - x0) / resolution_m)), max(2, round((y1 - y0) / resolution_m))
    return ElevationMap((x0, y0), resolution_m, np.full((ny, nx), np.nan), np.zeros((ny, nx), bool))


def fuse_points(elevation: ElevationMap, points_w: Array, config: MapConfig | None = None) -> ElevationMap:
    """A new map: ``elevation``'s observed cells fused with world-frame points (n, 3) on the same grid.

    Per cell, the binned value (max or percentile) of the new points is
    combined with the previous observed height by max, which for max binning
    equals binning the union of all clouds; unobserved (filled) cells are
    re-derived. Points outside the grid are ignored. The input map is unchanged.
    """
    config = config or MapConfig()
    points_w = np.asarray(points_w, dtype=np.float64).reshape(-1, 3)
    previous = np.where(elevation.observed, elevation.heights, np.nan)
    if len(points_w):
        new = bin_points(
            points_w, elevation.origin_xy_m, elevation.resolution_m, elevation.shape, config.binning, config.percentile
        )
        previous = np.fmax(previous, new)
    return finish_map(previous, elevation.origin_xy_m, elevation.resolution_m, config, elevation.notes)
