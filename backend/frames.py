"""Typed frames that cross the boundary between the simulated robot and the controller.

Only :mod:`backend.sim` knows how MuJoCo lays these out; everything else reads
these frames. Leg arrays are indexed by leg 0..5 (legs 1..6), then actuator
1..3 of that leg.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot_model.geometry import N_ACTUATORS_PER_LEG, N_LEGS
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


@dataclass(frozen=True)
class ActuatorCommand:
    """Force for each of the 18 actuators [N], shape (6, 3); positive extends."""

    force_n: Array

    def __post_init__(self) -> None:
        force = np.asarray(self.force_n, dtype=float)
        if force.size != N_LEGS * N_ACTUATORS_PER_LEG:
            raise ValueError(f"actuator command needs {N_LEGS * N_ACTUATORS_PER_LEG} forces, got shape {force.shape}")
        if not np.isfinite(force.sum()):  # any NaN or inf makes the sum non-finite (so does an absurd overflow)
            raise ValueError("actuator command contains a non-finite force")
        object.__setattr__(self, "force_n", force.reshape(ACTUATOR_SHAPE))
