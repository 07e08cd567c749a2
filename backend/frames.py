"""Typed frames that cross the boundary between the simulated robot and the controller.

Only :mod:`backend.world.sim` knows how MuJoCo lays these out; everything else reads
these frames. Leg arrays are indexed by leg 0..5 (legs 1..6), then actuator
1..3 of that leg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from backend.control.command import PUSH_MAX_DURATION_S, PUSH_MAX_FORCE_N  # defined once there
from robot_model.geometry import N_ACTUATORS_PER_LEG, N_LEGS, REFERENCE
from robot_model.rotations import Array

ACTUATOR_SHAPE = (N_LEGS, N_ACTUATORS_PER_LEG)


@dataclass(frozen=True)
class SensorFrame:
    """Everything the robot senses at one control tick, plus simulation ground truth.

    actuator_pos_m, actuator_vel_mps: encoder extensions and rates (6, 3);
    foot_force_w_n, foot_torque_w_nm: the wrench the ground exerts on each foot,
    world frame, torque about the foot-sphere centre (6, 3); imu_*: body IMU
    (specific force [m/s^2], angular rate [rad/s], orientation quaternion wxyz);
    body_*_w: ground-truth pose and twist of the body frame in the world.
    """

    time_s: float
    actuator_pos_m: Array
    actuator_vel_mps: Array
    foot_force_w_n: Array
    foot_torque_w_nm: Array
    imu_acc_mps2: Array
    imu_gyro_rad_s: Array
    imu_quat_wxyz: Array
    body_pos_w_m: Array
    body_quat_wxyz: Array
    body_vel_w_mps: Array
    body_angvel_w_rad_s: Array
    lidar_spindle_rad: float
    zmp_multibody_w_m: Array | None = None  # eq (23) ground truth, one tick old (None for two ticks after reset)
    body_on_ground: bool = False  # ground truth: the body (not a foot) touches the world


@dataclass(frozen=True)
class PushRequest:
    """A push on the body: world-frame force [N] for ``duration_s`` at a body-frame point [m] (None: the COM)."""

    force_w_n: tuple[float, float, float]
    duration_s: float
    point_body_m: tuple[float, float, float] | None = None

    def problem(self, body_half_extent_m: tuple[float, ...] = REFERENCE.body.shell_half_size_m) -> str | None:
        """Why this push cannot be applied to a body of these half extents [m] (a box), or None."""
        try:
            force = np.asarray(self.force_w_n, dtype=float)
        except (TypeError, ValueError):
            return f"push force must be 3 finite numbers [N], got {self.force_w_n!r}"
        if force.shape != (3,) or not np.all(np.isfinite(force)):
            return f"push force must be 3 finite numbers [N], got {self.force_w_n!r}"
        if float(np.linalg.norm(force)) > PUSH_MAX_FORCE_N:
            return f"push force {np.linalg.norm(force):.0f} N exceeds the {PUSH_MAX_FORCE_N:.0f} N limit"
        d = self.duration_s
        if (
            isinstance(d, bool)
            or not isinstance(d, int | float)
            or not (math.isfinite(d) and 0.0 < d <= PUSH_MAX_DURATION_S)
        ):
            return f"push duration must be in (0, {PUSH_MAX_DURATION_S:.0f}] s, got {d!r}"
        if self.point_body_m is not None:
            try:
                point = np.asarray(self.point_body_m, dtype=float)
            except (TypeError, ValueError):
                point = np.full(3, np.nan)
            half = np.array(body_half_extent_m, dtype=float)
            if point.shape != (3,) or not np.all(np.isfinite(point)) or np.any(np.abs(point) > half + 1e-9):
                return f"push point must lie on the body, within +-{half.tolist()} m, got {self.point_body_m!r}"
        return None


@dataclass(frozen=True)
class ActuatorCommand:
    """Force for each of the 18 actuators [N], shape (6, 3); positive extends.

    ``push`` carries an operator's (validated) push through to the simulator.
    """

    force_n: Array
    push: PushRequest | None = field(default=None)

    def __post_init__(self) -> None:
        force = np.asarray(self.force_n, dtype=float)
        if force.size != N_LEGS * N_ACTUATORS_PER_LEG:
            raise ValueError(f"actuator command needs {N_LEGS * N_ACTUATORS_PER_LEG} forces, got shape {force.shape}")
        if not np.isfinite(force.sum()):  # any NaN or inf makes the sum non-finite (so does an absurd overflow)
            raise ValueError("actuator command contains a non-finite force")
        object.__setattr__(self, "force_n", force.reshape(ACTUATOR_SHAPE))
