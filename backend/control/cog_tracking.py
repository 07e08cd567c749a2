"""Closed-loop COG tracking for the carrying gaits (paper 4.1.2: "track this trajectory strictly").

A COG shift (backend.control.carry) plans the body so that the *model* COG of
the planned state follows the quintic c_d(t). The joint servo is a PD without
integral action, so a loaded leg yields: with 15 kg held by the front feet the
walking legs' actuators lag their set-points by up to 3.6 mm, which the
parallel legs turn into up to 2.2 cm of foot displacement in the body frame
(measured). Open loop, the real COG then sat up to 2.0 cm from the planned one
relative to the support feet.

This block closes the loop on what the encoders see (carrying with two legs;
the controller leaves carrying with one leg open loop). During a COG shift it
computes the COG of robot and payload relative to the mean of the support
feet from the actuator extensions (leg FK) and the IMU's roll and pitch
(every ``measure_period_s``), compares it with c_d(t) relative to the planned
support feet, and integrates the difference into a horizontal body offset:

    e = (c_d - mean p_plan) - (c_meas - mean p_meas),   delta' = k e,   |delta| <= delta_max

The offset is added to the commanded body and to the held feet, which move
with it; support feet stay where they are in the world, so moving the body by
delta moves the COG relative to them. Between shifts (a leg swinging) the
offset is held: chasing the body's sway under a swinging leg (about 1 cm at
~2 Hz) fed the sway, and the next shift started up to 1.2 cm off (measured).
Once the load is put down the offset decays to zero with ``release_time_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from numba import types as nt

from backend.control.carry_model import Payload, cog_with_payload
from backend.control.feasibility import yaw_rotation
from backend.control.gaits import LegPhase
from backend.control.planner import PlannedState
from backend.control.stability_kernels import BOOL_IN
from backend.params import tunable, validate
from robot_model.geometry import RobotGeometry
from robot_model.kernels import IN1, IN2, OUT1, OUT2
from robot_model.kinematics import body_fk
from robot_model.rotations import Array, rpy_to_mat

__all__ = ["CogTracker", "CogTrackingConfig", "measured_cog_offset", "planned_cog_offset"]


@dataclass(frozen=True, kw_only=True)
class CogTrackingConfig:
    # integral gain on the COG error; measured: 20/s made the crawl rock and walk backwards
    gain_per_s: float = tunable(8.0, 0.0, 15.0, 0.5, "1/s")
    max_offset_m: float = tunable(0.05, 0.0, 0.1, 0.005, "m")  # the body offset is clipped here
    release_time_s: float = tunable(0.5, 0.05, 5.0, 0.05, "s")  # decay of the offset after carrying
    # the encoder COG (leg FK and the mass model, ~0.5 ms) is measured at this period; the error is held between
    measure_period_s: float = tunable(0.01, 0.002, 0.05, 0.002, "s")

    def __post_init__(self) -> None:
        validate(self)


def _support_legs(phases: tuple[LegPhase, ...]) -> list[int]:
    return [leg for leg, phase in enumerate(phases) if phase is LegPhase.STANCE]


def measured_cog_offset(
    geom: RobotGeometry, actuator_pos_m: Array, roll_pitch_rad: Array, supports: list[int], payload: Payload | None
) -> Array:
    """COG of robot and payload minus the mean of the support feet (2,) [m], from the encoders and the IMU,
    in the body's heading frame (yaw removed)."""
    R = rpy_to_mat(float(roll_pitch_rad[0]), float(roll_pitch_rad[1]), 0.0)
    feet = body_fk(geom, np.zeros(3), R, np.asarray(actuator_pos_m, dtype=float))
    c = cog_with_payload(geom, np.zeros(3), R, feet, payload)
    return c[:2] - feet[supports, :2].mean(axis=0)


def planned_cog_offset(plan: PlannedState, cog_xy: Array) -> Array:
    """The planned COG ``cog_xy`` (planner frame) minus the mean of the planned support feet (2,) [m], in the
    planned body's heading frame."""
    supports = _support_legs(plan.phases)
    world = np.asarray(cog_xy, dtype=float) - plan.feet_w_m[supports, :2].mean(axis=0)
    return yaw_rotation(float(plan.body_yaw_rad))[:2, :2].T @ world


class CogTracker:
    """The integral body offset (module docstring); one per controller."""

    def __init__(self, geom: RobotGeometry, config: CogTrackingConfig | None = None, *, dt_s: float) -> None:
        self.geom = geom
        self.config = config or CogTrackingConfig()
        self.dt_s = dt_s
        self.reset()

    def reset(self) -> None:
        self.offset_w_m = np.zeros(2)  # in the planner's world frame
        self.error_m = np.zeros(2)  # the last COG error, heading frame (zero when not tracking)
        self._next_measure_s = 0.0  # time into the shift of the next measurement
        self._shift_time_s: float | None = None

    @property
    def active(self) -> bool:
        offset = self.offset_w_m
        return bool(offset[0] != 0.0 or offset[1] != 0.0)

    def update(
        self,
        plan: PlannedState,
        actuator_pos_m: Array,
        roll_pitch_rad: Array,
        payload: Payload | None,
        cog_xy: Array | None,
    ) -> PlannedState:
        """The plan with its body and held feet moved by the offset. ``payload`` None: not carrying, the
        offset decays; ``cog_xy``: c_d(t) during a COG shift (tracked), None between shifts (held)."""
        cfg = self.config
        rate = np.zeros(2)
        supports = _support_legs(plan.phases)
        tracking = payload is not None and cog_xy is not None and len(supports) >= 3
        if not tracking:
            self.error_m, self._shift_time_s = np.zeros(2), None
        if payload is None:
            self.offset_w_m = self.offset_w_m * math.exp(-self.dt_s / cfg.release_time_s)
            if math.hypot(float(self.offset_w_m[0]), float(self.offset_w_m[1])) < 1e-5:
                self.offset_w_m = np.zeros(2)
            rate = -self.offset_w_m / cfg.release_time_s
        elif tracking:
            self._shift_time_s = 0.0 if self._shift_time_s is None else self._shift_time_s + self.dt_s
            if self._shift_time_s == 0.0 or self._shift_time_s >= self._next_measure_s - 1e-9:
                measured = measured_cog_offset(self.geom, actuator_pos_m, roll_pitch_rad, supports, payload)
                self.error_m = planned_cog_offset(plan, cog_xy) - measured
                self._next_measure_s = self._shift_time_s + cfg.measure_period_s
            c, s = math.cos(plan.body_yaw_rad), math.sin(plan.body_yaw_rad)  # the heading frame's error, in world
            ex, ey = self.error_m.tolist()
            rate = np.array([cfg.gain_per_s * (c * ex - s * ey), cfg.gain_per_s * (s * ex + c * ey)])
            offset = self.offset_w_m + self.dt_s * rate
            norm = math.hypot(float(offset[0]), float(offset[1]))
            if norm > cfg.max_offset_m:
                offset *= cfg.max_offset_m / norm
                rate = np.zeros(2)
            self.offset_w_m = offset
        return self._moved(plan, rate)

    def _moved(self, plan: PlannedState, rate: Array) -> PlannedState:
        """The plan with the body and the held feet moved by the offset, at its rate (2,)."""
        if not self.active:
            return plan
        held = np.array([phase is LegPhase.HELD for phase in plan.phases])
        body, body_vel = np.empty(3), np.empty(3)
        feet, feet_vel = np.empty((len(held), 3)), np.empty((len(held), 3))
        move_with_offset(
            plan.body_pos_w_m,
            plan.body_vel_w_mps,
            plan.feet_w_m,
            plan.feet_vel_w_mps,
            held,
            self.offset_w_m,
            rate,
            body,
            body_vel,
            feet,
            feet_vel,
        )
        return replace(plan, body_pos_w_m=body, body_vel_w_mps=body_vel, feet_w_m=feet, feet_vel_w_mps=feet_vel)


@njit(nt.void(IN1, IN1, IN2, IN2, BOOL_IN, IN1, IN1, OUT1, OUT1, OUT2, OUT2), cache=True, error_model="numpy")
def move_with_offset(
    body_pos_w_m: Array,
    body_vel_w_mps: Array,
    feet_w_m: Array,
    feet_vel_w_mps: Array,
    held: Array,
    offset_w_m: Array,
    rate_mps: Array,
    body_out: Array,
    body_vel_out: Array,
    feet_out: Array,
    feet_vel_out: Array,
) -> None:
    """Body and held feet (``held`` (n,)) moved by the horizontal offset (2,) at its rate (2,); other feet
    as they were. Into the outputs (3,), (3,), (n, 3), (n, 3)."""
    for a in range(3):
        body_out[a] = body_pos_w_m[a] + (offset_w_m[a] if a < 2 else 0.0)
        body_vel_out[a] = body_vel_w_mps[a] + (rate_mps[a] if a < 2 else 0.0)
    for i in range(feet_w_m.shape[0]):
        for a in range(3):
            moved = held[i] and a < 2
            feet_out[i, a] = feet_w_m[i, a] + (offset_w_m[a] if moved else 0.0)
            feet_vel_out[i, a] = feet_vel_w_mps[i, a] + (rate_mps[a] if moved else 0.0)
