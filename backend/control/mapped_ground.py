"""The ground the planner expects where it has a map: footholds and swing clearance from the elevation map.

With a terrain map (a loaded point cloud, or LIDAR sweeps), a swing need not
guess the ground from the plane through its footholds
(backend.control.local_ground): the map says how high the ground is where the
foot will land and what lies on the way. A foot-sphere of radius r resting on
the ground has its centre

    z_foot(p) = max{ h(q) : |q - p| <= r } + r + dz,

h the map's height; the disc maximum is taken over the centre and a ring of
samples. dz reconciles the map with the planner's frame: the scan's ground is
not exactly at z = 0 (about 1 cm on the bundled scans) and the planner's
frame drifts in height as the feet settle, so dz is the median, over the
footholds the map covers, of foothold z minus z_foot without dz (followed as
it drifts, never taken in a jump of more than 5 cm). The planner
frame also drifts in x-y from the world; ``shift_xy_m`` (planner minus world,
kept by the controller like the stairs' origin) maps between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from backend.perception.elevation import ElevationMap
from robot_model.rotations import Array

RING_SAMPLES = 8  # on a ring at RING_FRACTION of the foot radius, with the centre: the disc's highest point
RING_FRACTION = 0.7  # a sphere resting on an edge touches it inside its radius
PATH_SPACING_M = 0.02  # a swing path is checked for obstacles this often (the map's cell)
MAX_CALIBRATION_M = 0.05  # the map's offset from the footholds never jumps further than this at once


@dataclass
class MappedGround:
    """Expected foot-sphere heights from ``elevation`` (world frame), in the planner frame."""

    elevation: ElevationMap
    foot_radius_m: float
    shift_xy_m: Array  # (2,) planner minus world
    offset_m: float = 0.0  # dz: set by :meth:`calibrate`
    _ring: Array = field(init=False, repr=False)  # (RING_SAMPLES + 1, 2) disc samples about a foot's centre

    def __post_init__(self) -> None:
        angles = np.linspace(0.0, 2.0 * math.pi, RING_SAMPLES, endpoint=False)
        ring = RING_FRACTION * self.foot_radius_m * np.column_stack([np.cos(angles), np.sin(angles)])
        self._ring = np.vstack([np.zeros((1, 2)), ring])

    @classmethod
    def of(cls, elevation: ElevationMap, foot_radius_m: float) -> MappedGround:
        return cls(elevation, foot_radius_m, np.zeros(2))

    def _uncalibrated(self, xy_m: Array) -> Array:
        """z_foot without dz at planner-frame points (n, 2); NaN where any disc sample is unknown."""
        world = np.asarray(xy_m, dtype=float).reshape(-1, 2) - self.shift_xy_m
        samples = world[:, None, :] + self._ring[None, :, :]
        heights = self.elevation.height_at(samples, interpolate=False)
        top = np.max(heights, axis=1)  # NaN if any sample is unknown: an unknown part of the disc may be higher
        return top + self.foot_radius_m

    def calibrate(self, footholds_w_m: Array) -> bool:
        """Set dz from the footholds (n, 3) (planner frame); False (and dz kept) when no foothold is mapped or
        dz would jump by more than MAX_CALIBRATION_M (a wrong map or frame; the frame's slow drift, up to
        13 cm in a minute on rubble, is followed)."""
        feet = np.asarray(footholds_w_m, dtype=float)
        expected = self._uncalibrated(feet[:, :2])
        known = np.isfinite(expected)
        if not known.any():
            return False
        offset = float(np.median(feet[known, 2] - expected[known]))
        if abs(offset - self.offset_m) > MAX_CALIBRATION_M:
            return False
        self.offset_m = offset
        return True

    def foot_z(self, xy_m: Array) -> Array:
        """Expected foot-sphere centre z at planner-frame points (n, 2) [m]; NaN where unmapped."""
        return self._uncalibrated(xy_m) + self.offset_m

    def _disc_of(self, radius_m: float) -> Array:
        """The centre and a ring of samples at ``radius_m`` (RING_SAMPLES + 1, 2)."""
        return self._ring * (radius_m / (RING_FRACTION * self.foot_radius_m))

    def lowest_z(self, xy_m: Array, radius_m: float) -> float:
        """The lowest foot-sphere resting height within ``radius_m`` of a planner-frame point (2,) [m]: how far
        part of a foothold drops away (an edge of a hole); NaN where unmapped."""
        world = np.asarray(xy_m, dtype=float)[:2] - self.shift_xy_m
        heights = self.elevation.height_at(world + self._disc_of(radius_m), interpolate=False)
        return float(np.min(heights)) + self.foot_radius_m + self.offset_m

    def height_range(self, xy_m: Array, radius_m: float) -> Array:
        """The map's height range (max - min) over discs of ``radius_m`` about planner-frame points (n, 2) [m]:
        how much of a step a foot placed there would straddle; NaN where part of a disc is unmapped."""
        world = np.asarray(xy_m, dtype=float).reshape(-1, 2) - self.shift_xy_m
        disc = np.vstack([self._ring, self._disc_of(radius_m)])  # the foot's own ring, and one at radius_m
        heights = self.elevation.height_at(world[:, None, :] + disc[None, :, :], interpolate=False)
        return np.max(heights, axis=1) - np.min(heights, axis=1)

    def path_z(self, start_xy_m: Array, end_xy_m: Array) -> tuple[Array, Array]:
        """The foot-sphere centre z along the straight path start -> end, every PATH_SPACING_M: (fractions of
        the way (n,), z (n,) [m], NaN where unmapped)."""
        start, end = np.asarray(start_xy_m, dtype=float)[:2], np.asarray(end_xy_m, dtype=float)[:2]
        n = max(2, math.ceil(float(np.linalg.norm(end - start)) / PATH_SPACING_M) + 1)
        fractions = np.linspace(0.0, 1.0, n)
        return fractions, self.foot_z(start + fractions[:, None] * (end - start))

    def path_top_z(self, start_xy_m: Array, end_xy_m: Array) -> float:
        """The highest foot-sphere centre z along the straight path start -> end [m]; NaN if unmapped there."""
        return float(np.max(self.path_z(start_xy_m, end_xy_m)[1]))
