"""Simulated LMS111-class planar LIDAR on a rotating spindle: the math, with the ray cast passed in.

Sensor frame S: beams in its x-y plane at angles ``theta`` in
[-fov/2, fov/2] from +x, ``d_S = (cos theta, sin theta, 0)``. The scanner
sits on a spindle about the body x axis at ``mount_in_body_m``, its scan
plane containing the spindle axis: ``R_body_S = Rx(phi) Rx(90 deg)``, so at
spindle angle phi = 0 the scan plane is the body's x-z plane (forward, up,
down) and half a spindle turn sweeps the whole sphere but the blind cone.

A return: range ``r = r_true + N(0, range_noise_m)`` if ``min_range_m <=
r_true <= max_range_m`` and the beam is not dropped; a beam drops with
probability ``dropout_prob + dropout_far_prob * (r_true / max_range_m)^2``
(weak returns far away). The point is ``origin + r d_W``.

LMS111 figures (SICK data sheet): 270 deg field, 0.5 deg resolution at
50 Hz (541 beams a scan), 20 m range at 10 % reflectivity, statistical
error 12 mm (1 sigma).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from backend.params import tunable, validate

Array = np.ndarray

RayCast = Callable[[Array, Array, float], Array]
"""``cast(origins (n, 3) [m], directions (n, 3) unit, max_range_m) -> distances (n,) [m]``;
inf, NaN or negative (mj_multiRay's -1) mean no hit."""


@dataclass(frozen=True, kw_only=True)
class LidarConfig:
    fov_deg: float = tunable(270.0, 10.0, 360.0, 1.0, "deg")
    angular_step_deg: float = tunable(0.5, 0.1, 2.0, 0.05, "deg")
    max_range_m: float = tunable(20.0, 1.0, 80.0, 0.5, "m")
    min_range_m: float = tunable(0.05, 0.0, 1.0, 0.01, "m")
    range_noise_m: float = tunable(0.012, 0.0, 0.1, 0.001, "m")
    dropout_prob: float = tunable(0.01, 0.0, 0.5, 0.005, "")
    dropout_far_prob: float = tunable(0.2, 0.0, 1.0, 0.05, "")
    scan_rate_hz: float = tunable(50.0, 25.0, 100.0, 25.0, "Hz")
    spindle_rate_deg_s: float = tunable(50.0, 5.0, 360.0, 5.0, "deg/s")  # half a turn in 3.6 s

    def __post_init__(self) -> None:
        validate(self)

    @property
    def n_beams(self) -> int:
        return round(self.fov_deg / self.angular_step_deg) + 1

    @property
    def scans_per_sweep(self) -> int:
        """Scans in half a spindle turn (one full 3-D sweep)."""
        return max(1, round(180.0 / self.spindle_rate_deg_s * self.scan_rate_hz))


def beam_angles_rad(config: LidarConfig) -> Array:
    """Beam angles theta (n_beams,) [rad] in the scan plane, from -fov/2 to +fov/2."""
    half = np.deg2rad(config.fov_deg) / 2.0
    return np.linspace(-half, half, config.n_beams)


def beam_directions_sensor(config: LidarConfig) -> Array:
    """Unit beam directions in the sensor frame (n_beams, 3)."""
    theta = beam_angles_rad(config)
    return np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)])


def _rot_x(angle: float) -> Array:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def sensor_pose_w(
    body_pos_w: Array, R_w_body: Array, spindle_rad: float, mount_in_body_m: Array
) -> tuple[Array, Array]:
    """World position (3,) and orientation R_w_S (3, 3) of the scanner at a spindle angle."""
    R_w_body = np.asarray(R_w_body, dtype=np.float64)
    origin = np.asarray(body_pos_w, dtype=np.float64) + R_w_body @ np.asarray(mount_in_body_m, dtype=np.float64)
    return origin, R_w_body @ _rot_x(spindle_rad) @ _rot_x(np.pi / 2.0)


@dataclass(frozen=True)
class LidarScan:
    """One or more scans: ``points_w`` (k, 3) [m] of the returns; ``ranges_m`` (n,) per beam, NaN = no return."""

    points_w: Array
    ranges_m: Array
    origins_w: Array
    directions_w: Array


def returns(true_range_m: Array, config: LidarConfig, rng: np.random.Generator) -> Array:
    """Measured ranges (n,) [m] from true ones (inf/NaN/negative = no hit): noise and dropouts, NaN = no return."""
    r = np.asarray(true_range_m, dtype=np.float64)
    valid = np.isfinite(r) & (r >= config.min_range_m) & (r <= config.max_range_m)
    r_safe = np.where(valid, r, 0.0)
    p_drop = config.dropout_prob + config.dropout_far_prob * (r_safe / config.max_range_m) ** 2
    valid &= rng.random(r.shape) >= p_drop
    measured = r_safe + rng.normal(0.0, config.range_noise_m, r.shape)
    return np.where(valid & (measured > 0.0), measured, np.nan)


def simulate_rays(
    cast: RayCast, origins_w: Array, directions_w: Array, config: LidarConfig, rng: np.random.Generator
) -> LidarScan:
    """Cast given rays (n, 3) each, apply the sensor model, return world-frame points."""
    true = np.asarray(cast(origins_w, directions_w, config.max_range_m), dtype=np.float64)
    true = np.where(true < 0.0, np.inf, true)
    measured = returns(true, config, rng)
    ok = np.isfinite(measured)
    points = origins_w[ok] + directions_w[ok] * measured[ok, None]
    return LidarScan(points_w=points, ranges_m=measured, origins_w=origins_w, directions_w=directions_w)


def scan_rays(
    body_pos_w: Array, R_w_body: Array, spindle_rad: Array, mount_in_body_m: Array, config: LidarConfig
) -> tuple[Array, Array]:
    """Origins and unit directions (m * n_beams, 3) of the beams of scans at spindle angles (m,) [rad]."""
    beams = beam_directions_sensor(config)
    origins, directions = [], []
    for phi in np.atleast_1d(spindle_rad):
        origin, R = sensor_pose_w(body_pos_w, R_w_body, float(phi), mount_in_body_m)
        directions.append(beams @ R.T)
        origins.append(np.broadcast_to(origin, beams.shape))
    return np.concatenate(origins), np.concatenate(directions)


def simulate_scan(
    cast: RayCast,
    body_pos_w: Array,
    R_w_body: Array,
    spindle_rad: float,
    mount_in_body_m: Array,
    config: LidarConfig,
    rng: np.random.Generator,
) -> LidarScan:
    """One planar scan (n_beams rays) at the current spindle angle."""
    origins, directions = scan_rays(body_pos_w, R_w_body, spindle_rad, mount_in_body_m, config)
    return simulate_rays(cast, origins, directions, config, rng)


def sweep_angles_rad(config: LidarConfig, start_rad: float = 0.0) -> Array:
    """Spindle angles (scans_per_sweep,) [rad] of the scans in half a spindle turn."""
    n = config.scans_per_sweep
    return start_rad + np.arange(n) * (np.pi / n)


def simulate_sweep(
    cast: RayCast,
    body_pos_w: Array,
    R_w_body: Array,
    mount_in_body_m: Array,
    config: LidarConfig,
    rng: np.random.Generator,
    start_rad: float = 0.0,
) -> LidarScan:
    """A full 3-D sweep (half a spindle turn) from a standing robot, all rays in one ray cast."""
    origins, directions = scan_rays(body_pos_w, R_w_body, sweep_angles_rad(config, start_rad), mount_in_body_m, config)
    return simulate_rays(cast, origins, directions, config, rng)
