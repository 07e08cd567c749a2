"""Joint servo controller: tracks the 18 actuator set-points every control tick.

PD on actuator extension with velocity feed-forward, saturated at the
actuator's thrust:

    F = clip(kp (q_ref - q) + kv (qd_ref - qd), -F_max, F_max)

The gains come from a bandwidth omega and damping ratio zeta on the drive's
reflected inertia m (screw armature): kp = m omega^2, kv = 2 zeta omega m, so
the tracking error of one free actuator obeys e'' + 2 zeta omega e' + omega^2 e = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numba import types as nt

from backend.frames import ACTUATOR_SHAPE
from backend.params import tunable, validate
from robot_model.geometry import RobotGeometry
from robot_model.kernels import IN2, OUT2
from robot_model.rotations import Array


@dataclass(frozen=True, kw_only=True)
class ServoConfig:
    """Gains of the joint servo, as bandwidth and damping on the reflected drive inertia."""

    bandwidth_rad_s: float = tunable(100.0, 20.0, 200.0, 5.0, "rad/s")
    damping_ratio: float = tunable(0.5, 0.1, 1.5, 0.05)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class ServoGains:
    kp_n_per_m: float
    kv_n_s_per_m: float
    force_limit_n: float


def servo_gains(config: ServoConfig, reflected_mass_kg: float, force_limit_n: float) -> ServoGains:
    """kp = m omega^2, kv = 2 zeta omega m."""
    omega = config.bandwidth_rad_s
    return ServoGains(
        kp_n_per_m=reflected_mass_kg * omega**2,
        kv_n_s_per_m=2.0 * config.damping_ratio * omega * reflected_mass_kg,
        force_limit_n=force_limit_n,
    )


def servo_force(q: Array, qd: Array, q_ref: Array, qd_ref: Array, gains: ServoGains) -> Array:
    """F = clip(kp (q_ref - q) + kv (qd_ref - qd), +-F_max) [N], elementwise."""
    force = gains.kp_n_per_m * (q_ref - q) + gains.kv_n_s_per_m * (qd_ref - qd)
    return np.clip(force, -gains.force_limit_n, gains.force_limit_n)


@njit(
    nt.int64(IN2, IN2, IN2, IN2, nt.float64, nt.float64, nt.float64, OUT2, OUT2, nt.boolean[:, ::1]),
    cache=True,
    error_model="numpy",
)
def servo_kernel(
    q: Array,
    qd: Array,
    q_ref: Array,
    qd_ref: Array,
    kp: float,
    kv: float,
    force_limit_n: float,
    force_out: Array,
    error_out: Array,
    saturated_out: Array,
) -> int:
    """:func:`servo_force` compiled, with the tracking error q_ref - q and the saturation flags, all (n, 3),
    written in place. Returns 0, or 1 (2) when a position (velocity) set-point is not finite."""
    for i in range(q.shape[0]):
        for j in range(q.shape[1]):
            if not np.isfinite(q_ref[i, j]):
                return 1
            if not np.isfinite(qd_ref[i, j]):
                return 2
            error = q_ref[i, j] - q[i, j]
            force = min(max(kp * error + kv * (qd_ref[i, j] - qd[i, j]), -force_limit_n), force_limit_n)
            force_out[i, j], error_out[i, j] = force, error
            saturated_out[i, j] = abs(force) >= force_limit_n
    return 0


_ZERO_RATES = np.zeros(ACTUATOR_SHAPE)
_ZERO_RATES.setflags(write=False)


@dataclass(frozen=True)
class ServoOutput:
    force_n: Array  # (6, 3) [N]
    tracking_error_m: Array  # q_ref - q, (6, 3) [m]
    saturated: Array  # (6, 3) bool: force at the thrust limit


class JointServo:
    """Thin stateful wrapper: validates set-points and reports tracking error."""

    def __init__(self, config: ServoConfig, *, reflected_mass_kg: float, force_limit_n: float) -> None:
        self.config = config
        self.gains = servo_gains(config, reflected_mass_kg, force_limit_n)

    @classmethod
    def for_robot(cls, geom: RobotGeometry, config: ServoConfig | None = None) -> JointServo:
        """A servo tuned on the robot's screw armature and limited to its peak thrust."""
        return cls(
            config or ServoConfig(), reflected_mass_kg=geom.leg.screw_armature_kg, force_limit_n=geom.leg.peak_thrust_n
        )

    def reset(self) -> None:
        """The servo keeps no state between ticks."""

    def update(self, q_m: Array, qd_mps: Array, q_ref_m: Array, qd_ref_mps: Array | None = None) -> ServoOutput:
        """One tick: measured extensions/rates and set-points (6, 3) -> forces (6, 3)."""
        q_ref = np.asarray(q_ref_m, dtype=float)
        qd_ref = _ZERO_RATES if qd_ref_mps is None else np.asarray(qd_ref_mps, dtype=float)
        for name, value in (("position", q_ref), ("velocity", qd_ref)):
            if value.shape != ACTUATOR_SHAPE:
                raise ValueError(_bad_setpoint(name, value.shape))
        g = self.gains
        force, error = np.empty(ACTUATOR_SHAPE), np.empty(ACTUATOR_SHAPE)
        saturated = np.empty(ACTUATOR_SHAPE, dtype=bool)
        status = servo_kernel(
            np.asarray(q_m, dtype=float),
            np.asarray(qd_mps, dtype=float),
            q_ref,
            qd_ref,
            g.kp_n_per_m,
            g.kv_n_s_per_m,
            g.force_limit_n,
            force,
            error,
            saturated,
        )
        if status:
            raise ValueError(_bad_setpoint("position" if status == 1 else "velocity", q_ref.shape))
        return ServoOutput(force_n=force, tracking_error_m=error, saturated=saturated)


def _bad_setpoint(name: str, shape: tuple[int, ...]) -> str:
    return f"servo {name} set-point must be finite with shape {ACTUATOR_SHAPE}, got {shape}"
