"""The LIDAR on the robot: sweeps of the LMS111-class scanner on its rotating spindle, in the loop.

A sweep turns the spindle half a turn (``LidarConfig.spindle_rate_deg_s``);
at the scan rate the loop casts one planar scan of ``n_beams`` rays from the
scanner's pose (the measured body pose and the simulated spindle angle) against
the ground's ray-only mesh, through the sensor model of
:mod:`backend.perception.lidar` (range noise, dropouts). The points go out on
``hexapod/<id>/lidar`` as they come; at the end of the sweep they are fused
into the robot's own elevation map (built from what it has seen), which the
``map`` query returns with ``source=lidar``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from backend.frames import SensorFrame
from backend.perception import Binning, ElevationMap, LidarConfig, MapConfig, empty_map, fuse_points
from backend.perception.lidar import scan_rays, simulate_rays
from backend.world.sim import SimRobot
from robot_model.rotations import Array, quat_to_mat

MAPPED_HALF_EXTENT_M = 5.0  # the robot's own map covers this far around where the first sweep started
# Noisy returns (12 mm): the median of a cell's points beats their maximum (10.7 vs 12.1 mm RMS, bricks).
LIDAR_MAP = MapConfig(binning=Binning.PERCENTILE, percentile=50.0)


@dataclass
class LidarSweeper:
    """One sweep at a time; ``update`` once per tick."""

    config: LidarConfig = field(default_factory=LidarConfig)
    seed: int = 0
    mapped: ElevationMap | None = None
    _next_scan_s: float | None = None
    _travel_rad: float = 0.0
    _last_spindle_rad: float = 0.0
    _points: list[Array] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    @property
    def active(self) -> bool:
        return self._next_scan_s is not None

    @property
    def progress(self) -> float:
        return min(1.0, self._travel_rad / math.pi)

    def start(self, sim: SimRobot, frame: SensorFrame) -> None:
        """Spin the spindle up and scan from the next tick on."""
        self._next_scan_s, self._travel_rad = frame.time_s, 0.0
        self._last_spindle_rad = frame.lidar_spindle_rad
        self._points = []
        sim.set_spindle_rate(math.radians(self.config.spindle_rate_deg_s))

    def stop(self, sim: SimRobot) -> None:
        self._next_scan_s = None
        sim.set_spindle_rate(0.0)

    def reset_map(self) -> None:
        """Forget what was seen (a new terrain)."""
        self.mapped = None

    def update(self, sim: SimRobot, frame: SensorFrame) -> tuple[Array | None, bool]:
        """Scan when one is due: the new world-frame points (k, 3) or None, and whether the sweep just ended."""
        if self._next_scan_s is None or frame.time_s < self._next_scan_s - 1e-9:
            return None, False
        self._next_scan_s += 1.0 / self.config.scan_rate_hz
        self._travel_rad += abs(frame.lidar_spindle_rad - self._last_spindle_rad)
        self._last_spindle_rad = frame.lidar_spindle_rad
        R = quat_to_mat(frame.body_quat_wxyz)
        origins, directions = scan_rays(
            frame.body_pos_w_m, R, frame.lidar_spindle_rad, np.array(sim.geom.body.lidar_mount_in_body_m), self.config
        )
        scan = simulate_rays(lambda o, d, r: sim.cast_rays(o[0], d, r), origins, directions, self.config, self._rng)
        self._points.append(scan.points_w)
        if self._travel_rad < math.pi:
            return scan.points_w, False
        self.stop(sim)
        self._fuse(np.concatenate(self._points), frame.body_pos_w_m)
        return scan.points_w, True

    def _fuse(self, points_w: Array, centre_w: Array) -> None:
        if self.mapped is None:
            x, y = float(centre_w[0]), float(centre_w[1])
            r = MAPPED_HALF_EXTENT_M
            self.mapped = empty_map((x - r, x + r, y - r, y + r))
        self.mapped = fuse_points(self.mapped, points_w, LIDAR_MAP)

    @property
    def observed_map(self) -> ElevationMap | None:
        """The robot's map with only the cells its sweeps observed (filled cells unknown)."""
        m = self.mapped
        if m is None:
            return None
        return ElevationMap(m.origin_xy_m, m.resolution_m, np.where(m.observed, m.heights, np.nan), m.observed)

    @property
    def swept_points(self) -> int:
        return int(sum(len(p) for p in self._points))
