"""Elevation map: a 2.5-D grid of terrain heights, built from a point cloud.

Grid convention (the same as MuJoCo's heightfield, DESIGN.md 7): ``heights``
is (ny, nx), rows run along y with row 0 at the lowest y, columns along x.
Cell (i, j) covers ``origin_xy_m + ([j, j+1], [i, i+1]) * resolution_m`` and
its centre is ``origin_xy_m + (j + 0.5, i + 0.5) * resolution_m``.

Pipeline (:func:`build_elevation_map`): bin the points per cell (max, or a
percentile of the z in the cell), despike (a cell more than
``despike_threshold_m`` above or below all eight neighbours takes their
median), then fill the empty cells in two ways:

- **interpolated** (sparse sampling): an empty cell no farther than
  ``interpolate_spacings`` point spacings from an observed cell, with observed
  cells within that radius in all four quadrants around it (so the fill never
  extrapolates past the data's edge), takes the Gaussian-weighted mean of them
  (normalised convolution);
- **shadow-filled** (an occlusion in a dense scan): any other empty cell no
  farther than ``fill_max_gap_m`` takes the nearest observed height, which
  keeps the step of the object that cast the shadow.

Larger gaps stay **unknown** (NaN): metrics treat them as not traversable and
count them in ``unknown_fraction``; :mod:`backend.perception.mujoco_terrain`
fills them for contact as documented there. ``variance_m2`` is the height
uncertainty per cell (as elevation_mapping keeps one): an observed cell's
sample variance of its points' z plus the sensor floor, a filled cell's
``(FILL_SIGMA_PER_M * d)^2`` with d its distance to the nearest observed cell
(a prior: unseen ground may differ by a quarter of the way to the data).

:func:`resolution_for` chooses the grid from the point density: the finest of
``RESOLUTIONS_M`` at which the points fill at least ``MIN_COVERAGE`` of the
cells of their footprint. Grids are capped at ``max_cells_per_side`` cells per
side: a larger extent coarsens the resolution (and says so in ``notes``).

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
    interpolate_spacings: float = tunable(2.5, 0.0, 10.0, 0.5, "")  # how far interpolation reaches, in spacings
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
    variance_m2: Array | None = None  # (ny, nx) height variance [m^2], NaN where unknown; None: not estimated

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin_xy_m", (float(self.origin_xy_m[0]), float(self.origin_xy_m[1])))
        object.__setattr__(self, "heights", _readonly(np.asarray(self.heights, dtype=np.float64)))
        object.__setattr__(self, "observed", _readonly(np.asarray(self.observed, dtype=bool)))
        if self.variance_m2 is not None:
            object.__setattr__(self, "variance_m2", _readonly(np.asarray(self.variance_m2, dtype=np.float64)))
            if self.variance_m2.shape != self.heights.shape:
                raise ValueError("variance_m2 must have the shape of heights")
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
    def interpolated(self) -> Array:
        """(ny, nx) bool: a height that no point gave (interpolated or shadow-filled)."""
        return self.known & ~self.observed

    @property
    def interpolated_fraction(self) -> float:
        """Interpolated cells over known cells."""
        known = int(self.known.sum())
        return float(self.interpolated.sum()) / known if known else 0.0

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


def finish_map(
    raw: Array,
    origin_xy_m,
    resolution_m: float,
    config: MapConfig,
    notes=(),
    *,
    spacing_m: float | None = None,
    cell_variance_m2: Array | None = None,
) -> ElevationMap:
    """Despike and fill a binned (ny, nx) grid (NaN = empty) into an ElevationMap.

    With the points' ``spacing_m``, empty cells within ``interpolate_spacings`` spacings are interpolated
    where the data surround them, and the variance layer is made (``cell_variance_m2``: the observed
    cells' own); without, only the nearest-height fill (a fused LIDAR map)."""
    observed = np.isfinite(raw)
    heights = despike(raw, config.despike_threshold_m)
    if spacing_m is None:
        return ElevationMap(
            origin_xy_m, resolution_m, fill_holes(heights, config.fill_max_gap_m / resolution_m), observed, tuple(notes)
        )
    radius_cells = config.interpolate_spacings * spacing_m / resolution_m
    interpolated = interpolate_surrounded(heights, radius_cells)
    filled = fill_holes(interpolated, config.fill_max_gap_m / resolution_m)
    variance = fill_variance(observed, np.isfinite(filled), resolution_m, cell_variance_m2)
    return ElevationMap(origin_xy_m, resolution_m, filled, observed, tuple(notes), variance)


SENSOR_SIGMA_M = 0.01  # the floor of an observed cell's height uncertainty
FILL_SIGMA_PER_M = 0.25  # a filled cell's uncertainty per metre to the nearest observed cell


def interpolate_surrounded(heights: Array, radius_cells: float) -> Array:
    """Empty cells (NaN) with known cells within ``radius_cells`` in all four quadrants around them take the
    Gaussian-weighted mean (sigma = radius / 2) of the known heights; others stay NaN. (ny, nx)."""
    known = np.isfinite(heights)
    reach = int(np.floor(radius_cells))
    if reach < 1 or known.all() or not known.any():
        return heights.copy()
    size = reach + 1
    ahead, behind = -(size // 2), (size - 1) // 2  # windows [i, i + reach] and [i - reach, i]
    surrounded = ~known
    for oy in (ahead, behind):
        for ox in (ahead, behind):
            surrounded &= ndimage.maximum_filter(known, size=size, origin=(oy, ox), mode="constant", cval=False)
    if not surrounded.any():
        return heights.copy()
    sigma = max(radius_cells / 2.0, 0.5)
    weight = ndimage.gaussian_filter(known.astype(np.float64), sigma, mode="constant", truncate=2.0)
    total = ndimage.gaussian_filter(np.where(known, heights, 0.0), sigma, mode="constant", truncate=2.0)
    out = heights.copy()
    ok = surrounded & (weight > 1e-9)
    out[ok] = total[ok] / weight[ok]
    return out


def fill_variance(observed: Array, known: Array, resolution_m: float, cell_variance_m2: Array | None) -> Array:
    """The variance layer (see the module docstring): (ny, nx) [m^2], NaN where unknown."""
    own = np.zeros(observed.shape) if cell_variance_m2 is None else np.nan_to_num(cell_variance_m2)
    variance = np.where(observed, own + SENSOR_SIGMA_M**2, np.nan)
    filled = known & ~observed
    if filled.any() and observed.any():
        distance_m = ndimage.distance_transform_edt(~observed) * resolution_m
        variance[filled] = SENSOR_SIGMA_M**2 + (FILL_SIGMA_PER_M * distance_m[filled]) ** 2
    return variance


RESOLUTIONS_M = (0.02, 0.025, 0.03, 0.04, 0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)
MIN_COVERAGE = 0.5  # of the footprint's cells that must hold a point at the chosen resolution
FOOTPRINT_CELLS = 4  # the footprint: cells of FOOTPRINT_CELLS x the resolution that hold any point


def coverage(points_xy: Array, resolution_m: float) -> float:
    """Fraction of the fine cells (edge ``resolution_m``) inside the points' footprint that hold a point."""
    lo = np.array([points_xy[:, 0].min(), points_xy[:, 1].min()])
    fine = np.floor((points_xy - lo) / resolution_m).astype(np.int64)
    width = int(fine[:, 0].max()) + 1
    occupied = np.unique(fine[:, 1] * width + fine[:, 0])
    coarse_x, coarse_y = (occupied % width) // FOOTPRINT_CELLS, (occupied // width) // FOOTPRINT_CELLS
    footprint = np.unique(coarse_y * (width // FOOTPRINT_CELLS + 1) + coarse_x)
    return len(occupied) / (len(footprint) * FOOTPRINT_CELLS**2)


def point_spacing_m(points_xy: Array) -> float:
    """The points' mean spacing [m]: 1 / sqrt(points per square metre of their footprint at 10 cm cells,
    or coarser when sparse)."""
    for cell_m in (0.1, 0.5, 2.0, 10.0, 50.0):
        lo = np.array([points_xy[:, 0].min(), points_xy[:, 1].min()])
        cells = np.floor((points_xy - lo) / cell_m).astype(np.int64)
        width = int(cells[:, 0].max()) + 1
        occupied = len(np.unique(cells[:, 1] * width + cells[:, 0]))
        if len(points_xy) >= 2 * occupied or cell_m == 50.0:  # most cells hold two points or more
            return float(np.sqrt(occupied * cell_m**2 / len(points_xy)))
    raise AssertionError("unreachable")


def resolution_for(points_xy: Array, side_m: float, max_cells_per_side: int) -> float:
    """The finest of ``RESOLUTIONS_M`` whose coverage is at least ``MIN_COVERAGE`` and whose grid of a
    ``side_m`` square fits ``max_cells_per_side``; the coarsest when none reaches it."""
    floor = side_m / (max_cells_per_side - 1)
    for resolution in RESOLUTIONS_M:
        if resolution >= floor and coverage(points_xy, resolution) >= MIN_COVERAGE:
            return resolution
    return max(RESOLUTIONS_M[-1], floor)


def cell_variance(points: Array, origin_xy_m, resolution_m: float, shape: tuple[int, int]) -> Array:
    """Sample variance [m^2] of the z of the points in each cell, NaN where empty. (ny, nx)."""
    ny, nx = shape
    u = np.floor((points[:, 0] - origin_xy_m[0]) / resolution_m).astype(np.int64)
    v = np.floor((points[:, 1] - origin_xy_m[1]) / resolution_m).astype(np.int64)
    inside = (u >= 0) & (u < nx) & (v >= 0) & (v < ny)
    cell, z = (v * nx + u)[inside], points[inside, 2]
    count = np.bincount(cell, minlength=ny * nx)
    mean = np.bincount(cell, z, minlength=ny * nx) / np.maximum(count, 1)
    square = np.bincount(cell, (z - mean[cell]) ** 2, minlength=ny * nx)
    variance = np.where(count > 0, square / np.maximum(count, 1), np.nan)
    return variance.reshape(ny, nx)


def build_elevation_map(
    points: Array, config: MapConfig | None = None, *, extent_xy_m: tuple[float, float, float, float] | None = None
) -> ElevationMap:
    """Elevation map of a cloud (n, 3) [m] (terrain frame); ``extent_xy_m`` fixes the grid, else the points' bounds.

    Holes are interpolated at the points' own spacing and the variance layer is made (module docstring)."""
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
    spacing = point_spacing_m(points[:, :2])
    variance = cell_variance(points, origin, res, shape)
    return finish_map(raw, origin, res, config, notes, spacing_m=spacing, cell_variance_m2=variance)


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
