"""The region of interest (ROI): the window of a cloud that becomes the robot's world, and the overview.

A scan can be far larger than a simulated world (an airborne tile spans kilometres); the robot's world
is a square window of it, ``ROI_SIDE_M`` on a side by default, and the whole cloud stays available as an
:class:`Overview` (a coarse grid of counts and heights, and a thinned set of points to draw).

Unless the operator places the ROI, :func:`roi_centres` proposes centres, best first: the overview cells
whose points are dense enough to carry a foot (spacing at most ``MAX_FOOT_SPACING_M``) and whose
height spread (10th to 90th percentile) is small for their size, scored over a stance-sized
neighbourhood and weighted by density; a centre is the mean place of its cell's points. The loader
tries them in order until one holds a place to stand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from backend.perception.readers import TerrainError, column_max, column_min
from robot_model.rotations import Array

ROI_SIDE_M = 12.0  # the default world: room for a few metres of walking from any start inside it
MAX_ROI_SIDE_M = 40.0
OVERVIEW_CELLS = 128  # per side, at most
MIN_OVERVIEW_CELL_M = 0.5
OVERVIEW_POINTS = 20_000  # drawn in the console
MAX_FOOT_SPACING_M = 1.5  # sparser ground cannot place a foot with any confidence (airborne DEMs: 0.5-1.4 m)
FLAT_SPREAD_PER_M = 0.3  # an overview cell is flat when its height spread is under this per metre of cell
STANCE_M = 3.0  # the neighbourhood a stance needs, for the centre score
ROBUST_SAMPLE = 1_000_000


RoiBox = tuple[float, float, float, float]  # (x_min, x_max, y_min, y_max) [m] in the terrain frame


@dataclass(frozen=True, eq=False)
class Overview:
    """The whole cloud at a glance: bounds (2, 3) [m]; a grid of ``cell_m`` cells from ``origin_xy_m`` with
    point ``counts`` (ny, nx) and height ``spread_m`` (p90 - p10, NaN where empty); ``points_m`` (k, 3), a
    seeded thinning of the cloud for drawing."""

    bounds_m: Array
    origin_xy_m: tuple[float, float]
    cell_m: float
    counts: Array
    spread_m: Array
    points_m: Array
    centroid_xy_m: Array  # (ny, nx, 2): the mean place of each cell's points (NaN where empty)

    @property
    def extent_xy_m(self) -> RoiBox:
        lo, hi = self.bounds_m
        return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])

    def to_dict(self) -> dict:
        """The JSON-ready figures (no arrays)."""
        lo, hi = self.bounds_m
        return {
            "bounds_min_m": lo.tolist(),
            "bounds_max_m": hi.tolist(),
            "cell_m": self.cell_m,
            "points_drawn": len(self.points_m),
        }


def make_overview(points: Array) -> Overview:
    """The overview of a cloud (n, 3) [m]."""
    lo, hi = column_min(points), column_max(points)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 1e-6))
    cell = max(MIN_OVERVIEW_CELL_M, span / OVERVIEW_CELLS)
    nx = int((hi[0] - lo[0]) // cell) + 1
    ny = int((hi[1] - lo[1]) // cell) + 1
    rng = np.random.default_rng(0)
    sample = points if len(points) <= ROBUST_SAMPLE else points[rng.choice(len(points), ROBUST_SAMPLE, replace=False)]
    weight = len(points) / len(sample)
    j = ((sample[:, 0] - lo[0]) // cell).astype(np.int64)
    i = ((sample[:, 1] - lo[1]) // cell).astype(np.int64)
    cell_id = i * nx + j
    raw_counts = np.bincount(cell_id, minlength=ny * nx)
    counts = raw_counts * weight
    with np.errstate(invalid="ignore", divide="ignore"):
        centroid = np.stack(
            [np.bincount(cell_id, sample[:, k], minlength=ny * nx) / raw_counts for k in range(2)], axis=-1
        )
    order = np.lexsort((sample[:, 2], cell_id))
    sorted_cells, sorted_z = cell_id[order], sample[order, 2]
    starts = np.flatnonzero(np.r_[True, sorted_cells[1:] != sorted_cells[:-1]])
    sizes = np.diff(np.r_[starts, len(sorted_cells)])
    p10 = sorted_z[starts + np.floor(0.1 * (sizes - 1)).astype(np.int64)]
    p90 = sorted_z[starts + np.ceil(0.9 * (sizes - 1)).astype(np.int64)]
    spread = np.full(ny * nx, np.nan)
    spread[sorted_cells[starts]] = p90 - p10
    drawn = (
        points if len(points) <= OVERVIEW_POINTS else points[rng.choice(len(points), OVERVIEW_POINTS, replace=False)]
    )
    return Overview(
        np.stack([lo, hi]),
        (float(lo[0]), float(lo[1])),
        float(cell),
        counts.reshape(ny, nx),
        spread.reshape(ny, nx),
        np.ascontiguousarray(drawn, dtype=np.float64),
        centroid.reshape(ny, nx, 2),
    )


def roi_centres(overview: Overview, side_m: float, count: int = 3) -> list[tuple[float, float]]:
    """Up to ``count`` proposed ROI centres [m], best first, at least half a side apart."""
    cell = overview.cell_m
    density = overview.counts / (cell * cell)  # points per square metre
    dense = density >= 1.0 / MAX_FOOT_SPACING_M**2
    flat = np.nan_to_num(overview.spread_m, nan=np.inf) <= FLAT_SPREAD_PER_M * max(cell, 1.0)
    good = (dense & flat).astype(np.float64) * np.minimum(density * MAX_FOOT_SPACING_M**2, 100.0)
    window = max(1, round(STANCE_M / cell))
    score = ndimage.uniform_filter(good, size=window, mode="constant")
    if not np.any(score > 0):  # nothing dense and flat: the densest place
        score = ndimage.uniform_filter(overview.counts.astype(np.float64), size=window, mode="constant")
    centres: list[tuple[float, float]] = []
    for flat_index in np.argsort(-score, axis=None, kind="stable"):
        if len(centres) >= count or score.flat[flat_index] <= 0.0:
            break
        i, j = np.unravel_index(flat_index, score.shape)
        x, y = overview.centroid_xy_m[i, j]
        if not (np.isfinite(x) and np.isfinite(y)):  # an empty cell amid good ones: its middle
            x = overview.origin_xy_m[0] + (j + 0.5) * cell
            y = overview.origin_xy_m[1] + (i + 0.5) * cell
        if all(math.hypot(x - cx, y - cy) >= 0.5 * side_m for cx, cy in centres):
            centres.append((float(x), float(y)))
    return centres or [_middle(overview)]


def roi_around(centre_xy_m: tuple[float, float], side_m: float, overview: Overview) -> RoiBox:
    """A ``side_m`` square around a centre, moved (not shrunk) to lie inside the cloud where it fits."""
    x0, x1, y0, y1 = overview.extent_xy_m
    half = 0.5 * side_m

    def place(c: float, lo: float, hi: float) -> tuple[float, float]:
        if hi - lo <= side_m:
            return lo, hi
        c = min(max(c, lo + half), hi - half)
        return c - half, c + half

    ax, bx = place(centre_xy_m[0], x0, x1)
    ay, by = place(centre_xy_m[1], y0, y1)
    return ax, bx, ay, by


def check_roi(roi: RoiBox, overview: Overview) -> RoiBox:
    """An operator's ROI, validated: finite, ordered, at most ``MAX_ROI_SIDE_M`` a side, overlapping the cloud."""
    x0, x1, y0, y1 = (float(v) for v in roi)
    if not all(math.isfinite(v) for v in (x0, x1, y0, y1)) or not (x0 < x1 and y0 < y1):
        raise TerrainError(f"ROI must be x0 < x1 and y0 < y1, finite [m], got {roi}")
    if max(x1 - x0, y1 - y0) > MAX_ROI_SIDE_M:
        raise TerrainError(f"ROI {x1 - x0:.1f} x {y1 - y0:.1f} m is larger than the {MAX_ROI_SIDE_M:g} m a world holds")
    cx0, cx1, cy0, cy1 = overview.extent_xy_m
    if x1 < cx0 or x0 > cx1 or y1 < cy0 or y0 > cy1:
        raise TerrainError(
            f"ROI [{x0:.1f}, {x1:.1f}] x [{y0:.1f}, {y1:.1f}] m lies outside the cloud "
            f"([{cx0:.1f}, {cx1:.1f}] x [{cy0:.1f}, {cy1:.1f}] m)"
        )
    return x0, x1, y0, y1


def _middle(overview: Overview) -> tuple[float, float]:
    x0, x1, y0, y1 = overview.extent_xy_m
    return 0.5 * (x0 + x1), 0.5 * (y0 + y1)
