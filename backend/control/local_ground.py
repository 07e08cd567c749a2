"""The local ground a blind robot expects: the least-squares plane through its footholds.

With touch-down sensing the planner must guess how high the ground is where
the body stands, and where a swing foot will land on a spot its map lacks.
The footholds are the only ground it has touched, so the guess is the plane

    z(p) = z_c + g . (p - c),    p = (x, y),

fitted to them by least squares (c: their centroid, z_c: their mean height,
g: the gradient). On a slope it extrapolates the slope; on rubble it averages
the stones. The gradient is capped at ``max_slope_rad``: six footholds on rough
ground can tilt a fit further than any slope the robot walks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_model.rotations import Array

MAX_GROUND_SLOPE_DEG = 20.0  # steeper than the auto gait's slope limit, far below where the robot would slide
MIN_SPREAD_M = 0.05  # footholds spread less than this across some direction: too collinear to give a tilt


@dataclass(frozen=True)
class GroundPlane:
    """z(p) = height_m + gradient . (p - centre_xy_m), world frame [m]."""

    centre_xy_m: Array  # (2,)
    height_m: float
    gradient: Array  # (2,) dz/dx, dz/dy

    def height_at(self, xy_m: Array) -> float:
        """Expected ground height at ``xy_m`` (2,) [m]."""
        d = np.asarray(xy_m, dtype=float)[:2] - self.centre_xy_m
        return float(self.height_m + self.gradient[0] * d[0] + self.gradient[1] * d[1])

    @property
    def slope_rad(self) -> float:
        return math.atan(float(np.hypot(*self.gradient)))


def fit_ground_plane(points_w_m: Array, max_slope_rad: float = math.radians(MAX_GROUND_SLOPE_DEG)) -> GroundPlane:
    """Least-squares plane through ``points_w_m`` (n, 3), n >= 1; level when the points are (nearly)
    collinear, and its slope capped at ``max_slope_rad`` (the plane still passes through the mean)."""
    pts = np.asarray(points_w_m, dtype=float)
    if pts.ndim != 2 or pts.shape[0] < 1 or pts.shape[1] != 3 or not np.isfinite(pts).all():
        raise ValueError(f"ground points must be a finite (n, 3) array with n >= 1, got shape {pts.shape}")
    centre, height = pts[:, :2].mean(axis=0), float(pts[:, 2].mean())
    d = pts[:, :2] - centre
    gradient = np.zeros(2)
    if len(pts) >= 3 and np.linalg.svd(d, compute_uv=False)[-1] / math.sqrt(len(pts)) >= MIN_SPREAD_M:
        gradient = np.linalg.lstsq(d, pts[:, 2] - height, rcond=None)[0]
        limit = math.tan(max_slope_rad)
        norm = float(np.hypot(*gradient))
        if norm > limit:
            gradient = gradient * (limit / norm)
    return GroundPlane(centre, height, gradient)
