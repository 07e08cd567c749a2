"""Body posture over uneven footholds: keep the body level (roll and pitch), or at the plan's pitch.

Height above the local ground is the planner's part (with touch-down sensing it
plans the body ``body height`` above the plane through the six footholds,
touched-down feet at their measured positions, so its workspace check covers it). Level is
this block's: an integral trim on the IMU's roll and pitch less the plan's
(level, or pitched with a slope), c' = -k (measured - planned) (k =
``tilt_gain_per_s``), clipped to ``max_tilt_deg``; the commanded
body rotation becomes R_plan Ry(pitch_c) Rx(roll_c). With the footholds where
the feet really are, the plan's level body is already nearly level; the trim
takes out what the legs' finite stiffness, sag and the compliance offsets leave.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from backend.control.compliance_kernels import level_rotation
from backend.control.planner import PlannedState
from backend.params import tunable, validate
from robot_model.rotations import Array, mat_to_rpy, rot_x, rot_y


@dataclass(frozen=True, kw_only=True)
class PostureConfig:
    enabled: bool = True
    tilt_gain_per_s: float = tunable(1.0, 0.0, 10.0, 0.1, "1/s")
    max_tilt_deg: float = tunable(5.0, 0.0, 15.0, 0.5, "deg")

    def __post_init__(self) -> None:
        validate(self)


def leveled_rotation(body_rot_w: Array, roll_rad: float, pitch_rad: float) -> Array:
    """R = R_plan Ry(pitch) Rx(roll) from the plan's rotation (3, 3), Rz(yaw) or Rz(yaw) Ry(pitch_plan)."""
    return body_rot_w @ rot_y(pitch_rad) @ rot_x(roll_rad)


class PostureController:
    """Thin stateful block around the pure function above."""

    def __init__(self, config: PostureConfig | None = None, *, dt_s: float = 0.002) -> None:
        self.config = config or PostureConfig()
        self.dt_s = dt_s
        self.tilt_rad = np.zeros(2)  # roll, pitch trims

    def reset(self) -> None:
        self.tilt_rad = np.zeros(2)

    def update(self, plan: PlannedState, measured_rpy_rad: Array) -> PlannedState:
        """The plan with the body trimmed level, from the measured roll and pitch (3,) [rad]."""
        cfg = self.config
        if not cfg.enabled:
            return plan
        rot = np.empty((3, 3))  # compiled: backend.control.compliance_kernels.level_rotation
        gain_dt, max_tilt = cfg.tilt_gain_per_s * self.dt_s, math.radians(cfg.max_tilt_deg)
        level_rotation(
            plan.body_rot_w, np.asarray(measured_rpy_rad, dtype=float), self.tilt_rad, gain_dt, max_tilt, rot
        )
        return replace(plan, body_rot_w=rot)

    def update_reference(self, plan: PlannedState, measured_rpy_rad: Array) -> PlannedState:
        """:meth:`update` in numpy, its definition."""
        cfg = self.config
        if not cfg.enabled:
            return plan
        max_tilt = math.radians(cfg.max_tilt_deg)
        error = np.asarray(measured_rpy_rad[:2], dtype=float) - mat_to_rpy(plan.body_rot_w)[:2]
        trim = self.tilt_rad - cfg.tilt_gain_per_s * self.dt_s * error
        self.tilt_rad = np.clip(trim, -max_tilt, max_tilt)
        rot = leveled_rotation(plan.body_rot_w, float(self.tilt_rad[0]), float(self.tilt_rad[1]))
        return replace(plan, body_rot_w=rot)
