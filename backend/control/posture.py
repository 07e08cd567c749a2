"""Body posture over uneven footholds: keep the body level and at its height above the local ground.

- Height: the local ground is the mean height of the six footholds (where each
  foot stands or last stood, touched-down feet at their measured positions);
  the body rides ``body height`` above it, i.e. the plan's body z is raised by
  dz = mean(foothold z) - planned ground z, through a first-order lag of time
  constant ``height_time_constant_s`` (no jump when a foot lands on a brick).
- Level: an integral trim on the IMU's roll and pitch, c' = -k (roll, pitch)
  (k = ``tilt_gain_per_s``), clipped to ``max_tilt_deg``; the commanded body
  rotation becomes Rz(yaw) Ry(pitch_c) Rx(roll_c). With the footholds where
  the feet really are, the plan's level body is already level; the trim takes
  out what the legs' finite stiffness and the compliance offsets leave.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from backend.control.planner import PlannedState
from backend.params import tunable, validate
from robot_model.rotations import Array, rot_x, rot_y


@dataclass(frozen=True, kw_only=True)
class PostureConfig:
    enabled: bool = True
    height_time_constant_s: float = tunable(0.8, 0.05, 10.0, 0.05, "s")
    max_height_offset_m: float = tunable(0.1, 0.0, 0.15, 0.005, "m")
    tilt_gain_per_s: float = tunable(1.0, 0.0, 10.0, 0.1, "1/s")
    max_tilt_deg: float = tunable(5.0, 0.0, 15.0, 0.5, "deg")

    def __post_init__(self) -> None:
        validate(self)


def local_ground_offset_m(footholds_w_m: Array, planned_ground_z_m: float) -> float:
    """Mean foothold height (6, 3) above the ground the planner assumed [m]."""
    return float(np.mean(np.asarray(footholds_w_m, dtype=float)[:, 2])) - planned_ground_z_m


def leveled_rotation(body_rot_w: Array, roll_rad: float, pitch_rad: float) -> Array:
    """R = Rz(yaw) Ry(pitch) Rx(roll) from the plan's yaw-only rotation (3, 3)."""
    return body_rot_w @ rot_y(pitch_rad) @ rot_x(roll_rad)


class PostureController:
    """Thin stateful block around the two pure functions above."""

    def __init__(self, config: PostureConfig | None = None, *, planned_ground_z_m: float, dt_s: float = 0.002) -> None:
        self.config = config or PostureConfig()
        self.planned_ground_z_m = planned_ground_z_m
        self.dt_s = dt_s
        self.height_offset_m = 0.0
        self.tilt_rad = np.zeros(2)  # roll, pitch trims

    def reset(self) -> None:
        self.height_offset_m = 0.0
        self.tilt_rad = np.zeros(2)

    def update(self, plan: PlannedState, footholds_w_m: Array, measured_rpy_rad: Array) -> PlannedState:
        """The plan with the body raised to the local ground and trimmed level."""
        cfg = self.config
        if not cfg.enabled:
            return plan
        limit = cfg.max_height_offset_m
        target = min(max(local_ground_offset_m(footholds_w_m, self.planned_ground_z_m), -limit), limit)
        self.height_offset_m += (target - self.height_offset_m) * min(1.0, self.dt_s / cfg.height_time_constant_s)
        max_tilt = math.radians(cfg.max_tilt_deg)
        trim = self.tilt_rad - cfg.tilt_gain_per_s * self.dt_s * np.asarray(measured_rpy_rad[:2], dtype=float)
        self.tilt_rad = np.clip(trim, -max_tilt, max_tilt)
        body = plan.body_pos_w_m.copy()
        body[2] += self.height_offset_m
        rot = leveled_rotation(plan.body_rot_w, float(self.tilt_rad[0]), float(self.tilt_rad[1]))
        return replace(plan, body_pos_w_m=body, body_rot_w=rot)
