"""Terrain metrics per cell and summaries of the region ahead of the robot.

ANYmal-style traversability (Wermelinger et al. 2016), scaled to this robot:

- slope: the angle of the least-squares plane ``z = a + b x + c y`` through
  the known cells of a ``plane_window_m`` box, ``atan(sqrt(b^2 + c^2))``;
- roughness: the RMS residual of that plane fit [m];
- step height: ``max - min`` of the known heights in a ``step_window_m`` box [m];
- traversability ``t = 1 - sum_k w_k m_k / m_k,crit`` clipped to [0, 1], and 0
  when any metric exceeds its critical value.

The plane fit comes from box-filtered weighted moments (weight 1 on known
cells, 0 on unknown), so one fit per cell costs nine box filters. Cells whose
window holds fewer than ``min_known_fraction`` known cells, and unknown cells,
get NaN metrics: they count as unknown, never as traversable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from backend.params import tunable, validate
from backend.perception.elevation import ElevationMap

Array = np.ndarray


@dataclass(frozen=True, kw_only=True)
class MetricsConfig:
    """Windows and critical values. Step: the swing clears 0.15 m at most (GaitParams.step_height_m)."""

    plane_window_m: float = tunable(0.20, 0.04, 1.0, 0.02, "m")
    step_window_m: float = tunable(0.12, 0.04, 1.0, 0.02, "m")
    critical_slope_deg: float = tunable(25.0, 5.0, 60.0, 1.0, "deg")
    critical_step_m: float = tunable(0.15, 0.02, 0.40, 0.01, "m")
    critical_roughness_m: float = tunable(0.04, 0.005, 0.2, 0.005, "m")
    weight_slope: float = tunable(0.4, 0.0, 1.0, 0.05, "")
    weight_step: float = tunable(0.4, 0.0, 1.0, 0.05, "")
    weight_roughness: float = tunable(0.2, 0.0, 1.0, 0.05, "")
    min_known_fraction: float = tunable(0.3, 0.05, 1.0, 0.05, "")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, eq=False)
class TerrainMetrics:
    """Per-cell metrics of ``elevation``, each (ny, nx), NaN where unknown."""

    elevation: ElevationMap
    slope_rad: Array
    step_m: Array
    roughness_m: Array
    traversability: Array
    config: MetricsConfig


def _window_cells(window_m: float, resolution_m: float) -> int:
    return max(3, 2 * round(window_m / resolution_m / 2.0) + 1)


def plane_fit(heights: Array, resolution_m: float, window_cells: int, min_known: float) -> tuple[Array, Array]:
    """Slope [rad] and RMS residual [m] of the plane fitted in a window around each cell; (ny, nx) each."""
    known = np.isfinite(heights)
    w = known.astype(np.float64)
    ny, nx = heights.shape
    y, x = np.mgrid[0:ny, 0:nx].astype(np.float64) * resolution_m
    x -= x.mean()
    y -= y.mean()
    z = np.where(known, heights, 0.0)
    z0 = float(z[known].mean()) if known.any() else 0.0
    z = np.where(known, z - z0, 0.0)

    def box(a: Array) -> Array:
        return ndimage.uniform_filter(a, size=window_cells, mode="constant", cval=0.0)

    sw = box(w)
    enough = known & (sw >= min_known)
    sw_safe = np.where(enough, sw, 1.0)
    mx, my, mz = box(w * x) / sw_safe, box(w * y) / sw_safe, box(z) / sw_safe
    cxx = box(w * x * x) / sw_safe - mx * mx
    cyy = box(w * y * y) / sw_safe - my * my
    cxy = box(w * x * y) / sw_safe - mx * my
    cxz = box(x * z) / sw_safe - mx * mz
    cyz = box(y * z) / sw_safe - my * mz
    czz = box(z * z) / sw_safe - mz * mz
    det = cxx * cyy - cxy * cxy
    ok = enough & (det > 1e-12 * resolution_m**4)
    det = np.where(ok, det, 1.0)
    b = (cxz * cyy - cyz * cxy) / det
    c = (cyz * cxx - cxz * cxy) / det
    residual = np.maximum(czz - b * cxz - c * cyz, 0.0)
    slope = np.where(ok, np.arctan(np.hypot(b, c)), np.nan)
    return slope, np.where(ok, np.sqrt(residual), np.nan)


def step_height(heights: Array, window_cells: int) -> Array:
    """max - min of the known heights in a window around each known cell [m]; (ny, nx)."""
    known = np.isfinite(heights)
    hi = ndimage.maximum_filter(np.where(known, heights, -np.inf), size=window_cells, mode="nearest")
    lo = ndimage.minimum_filter(np.where(known, heights, np.inf), size=window_cells, mode="nearest")
    return np.where(known, hi - lo, np.nan)


def traversability(slope_rad: Array, step_m: Array, roughness_m: Array, config: MetricsConfig) -> Array:
    """t = 1 - sum w_k m_k / m_crit, 0 past any critical value, NaN where a metric is NaN; (ny, nx)."""
    ratios = (
        slope_rad / np.deg2rad(config.critical_slope_deg),
        step_m / config.critical_step_m,
        roughness_m / config.critical_roughness_m,
    )
    weights = (config.weight_slope, config.weight_step, config.weight_roughness)
    total = sum(weights) or 1.0
    score = 1.0 - sum(w * r for w, r in zip(weights, ratios, strict=True)) / total
    with np.errstate(invalid="ignore"):
        over = (ratios[0] > 1.0) | (ratios[1] > 1.0) | (ratios[2] > 1.0)
    score = np.where(over, 0.0, np.clip(score, 0.0, 1.0))
    return np.where(np.isfinite(slope_rad) & np.isfinite(step_m) & np.isfinite(roughness_m), score, np.nan)


def terrain_metrics(elevation: ElevationMap, config: MetricsConfig | None = None) -> TerrainMetrics:
    """Slope, step height, roughness and traversability of every cell of a map."""
    config = config or MetricsConfig()
    res = elevation.resolution_m
    plane_cells = _window_cells(config.plane_window_m, res)
    slope, rough = plane_fit(elevation.heights, res, plane_cells, config.min_known_fraction)
    step = step_height(elevation.heights, _window_cells(config.step_window_m, res))
    step = np.where(np.isfinite(slope), step, np.nan)
    score = traversability(slope, step, rough, config)
    if elevation.variance_m2 is not None:  # a height no point gave is riskier, the more the less certain
        filled = elevation.interpolated
        sigma = np.sqrt(np.where(filled, elevation.variance_m2, 0.0))
        score = np.where(filled, score * (1.0 - np.clip(sigma / config.critical_step_m, 0.0, 1.0)), score)
    return TerrainMetrics(elevation, slope, step, rough, score, config)


@dataclass(frozen=True)
class TerrainSummary:
    """Figures of a region of the map. Metrics over known cells; NaN when none is known."""

    cells: int
    unknown_fraction: float
    max_step_m: float
    p95_step_m: float  # robust against the odd noise spike of a scanned cloud
    max_slope_rad: float
    p95_slope_rad: float
    mean_roughness_m: float
    p95_roughness_m: float
    min_traversability: float
    mean_traversability: float
    untraversable_fraction: float  # of the known cells, those with traversability 0
    height_range_m: float

    def to_dict(self) -> dict[str, float | int]:
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in self.__dict__.items()}


def _p95(values: Array) -> float:
    """``np.percentile(values, 95)`` (its default linear interpolation) of a non-empty array, by a partial sort
    (several times cheaper: it runs inside a control tick)."""
    rank = 0.95 * (values.size - 1)
    lo = math.floor(rank)
    hi = min(lo + 1, values.size - 1)
    part = np.partition(values, (lo, hi))
    return float(part[lo] + (rank - lo) * (part[hi] - part[lo]))


def summarise(
    metrics: TerrainMetrics, mask: Array | None = None, window: tuple[slice, slice] | None = None
) -> TerrainSummary:
    """Summary of the cells selected by ``mask`` (ny, nx) bool, default all; with ``window`` (rows, columns) the
    mask covers that window of the map only (the cells outside it are not selected)."""
    cut = (slice(None), slice(None)) if window is None else window
    shape = metrics.elevation.heights[cut].shape
    mask = np.ones(shape, dtype=bool) if mask is None else mask
    n = int(mask.sum())
    valid = mask & np.isfinite(metrics.traversability[cut])

    def stat(fn, a: Array) -> float:
        values = a[cut][valid]
        return float(fn(values)) if values.size else float("nan")

    heights = metrics.elevation.heights[cut][mask & metrics.elevation.known[cut]]
    return TerrainSummary(
        cells=n,
        unknown_fraction=float(1.0 - valid.sum() / n) if n else 1.0,
        max_step_m=stat(np.max, metrics.step_m),
        p95_step_m=stat(_p95, metrics.step_m),
        max_slope_rad=stat(np.max, metrics.slope_rad),
        p95_slope_rad=stat(_p95, metrics.slope_rad),
        mean_roughness_m=stat(np.mean, metrics.roughness_m),
        p95_roughness_m=stat(_p95, metrics.roughness_m),
        min_traversability=stat(np.min, metrics.traversability),
        mean_traversability=stat(np.mean, metrics.traversability),
        untraversable_fraction=stat(lambda v: np.mean(v <= 0.0), metrics.traversability),
        height_range_m=float(np.ptp(heights)) if heights.size else float("nan"),
    )


def _region_ahead(
    elevation: ElevationMap, pose_xy_yaw: tuple[float, float, float], start_m: float, length_m: float, width_m: float
) -> tuple[tuple[slice, slice], Array]:
    """The cells whose centres lie in the rectangle [start, start + length] x [-width/2, width/2] of the pose's
    frame: the rectangle's bounding window of the map (rows, columns; empty when off the map) and the mask of the
    cells in it that lie inside. The rest of the map is never touched (this runs inside a control tick)."""
    x, y, yaw = pose_xy_yaw
    c, s = math.cos(yaw), math.sin(yaw)
    corners = [
        (x + c * f - s * w, y + s * f + c * w)
        for f in (start_m, start_m + length_m)
        for w in (-width_m / 2, width_m / 2)
    ]
    cx0, cx1 = min(p[0] for p in corners), max(p[0] for p in corners)
    cy0, cy1 = min(p[1] for p in corners), max(p[1] for p in corners)
    ny, nx = elevation.shape
    x0, y0 = elevation.origin_xy_m
    r = elevation.resolution_m
    cols = slice(min(max(math.floor((cx0 - x0) / r), 0), nx), min(max(math.ceil((cx1 - x0) / r), 0), nx))
    rows = slice(min(max(math.floor((cy0 - y0) / r), 0), ny), min(max(math.ceil((cy1 - y0) / r), 0), ny))
    xs, ys = elevation.cell_centres()
    X, Y = (xs[cols] - x)[None, :], (ys[rows] - y)[:, None]
    forward, left = c * X + s * Y, -s * X + c * Y
    inside = (forward >= start_m) & (forward <= start_m + length_m) & (np.abs(left) <= width_m / 2.0)
    return (rows, cols), inside


def terrain_ahead(
    metrics: TerrainMetrics,
    pose_xy_yaw: tuple[float, float, float],
    *,
    start_m: float = 0.3,
    length_m: float = 1.0,
    width_m: float = 1.5,
) -> TerrainSummary:
    """Summary of the region ahead of a robot at (x, y, yaw) [m, m, rad]: what a gait selector needs.

    Defaults: from 0.3 m ahead of the body centre (the front feet stand at
    +0.52 m) over one metre, 1.5 m wide (the feet span 1.38 m). Cells outside
    the map count as unknown.
    """
    window, inside = _region_ahead(metrics.elevation, pose_xy_yaw, start_m, length_m, width_m)
    summary = summarise(metrics, inside, window)
    cell_area = metrics.elevation.resolution_m**2
    expected = max(1, round(length_m * width_m / cell_area))
    if summary.cells < expected:  # part of the rectangle lies off the map: unknown
        known = (1.0 - summary.unknown_fraction) * summary.cells
        summary = TerrainSummary(**{**summary.__dict__, "cells": expected, "unknown_fraction": 1.0 - known / expected})
    return summary
