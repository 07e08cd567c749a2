"""Carrying motion: the COG-shift trajectory (eqs 10-17), held feet fixed in the body, take-up and the
take-up check (backend.control.carry)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.control.carry_config import (
    COG_SHIFT_DT_S,
    CarryConfig,
    payload_for,
)
from backend.control.carry_model import (
    Payload,
    cog_target,
    cog_with_payload,
)
from backend.control.cog_motion import body_velocity_for_cog
from backend.control.feasibility import yaw_rotation
from backend.control.gaits import CARRY_GAITS, Gait
from backend.control.trajectory import Quintic
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.kinematics import body_ik, cross
from robot_model.leg import limit_margins
from robot_model.rotations import Array


@dataclass(frozen=True)
class BodyFixedFoot:
    """A held foot: fixed at ``foot_in_body_m`` (3,) in the body frame while the body follows ``body``."""

    body: object  # a body trajectory: (tau) -> (x, y, z, yaw) position, rate, acceleration
    foot_in_body_m: Array
    duration_s: float

    def __call__(self, t_s: float) -> tuple[Array, Array]:
        pos, vel, _ = self.body(t_s)  # type: ignore[operator]
        r = yaw_rotation(float(pos[3])) @ self.foot_in_body_m
        w = np.array([0.0, 0.0, vel[3]])
        return pos[:3] + r, vel[:3] + cross(w, r)

    @property
    def end_w_m(self) -> Array:
        return self(self.duration_s)[0]


class CogShiftTrajectory:
    """Body (x, y, z, yaw) that makes the model COG follow a quintic to ``target_xy`` (module docstring).

    Sampled at COG_SHIFT_DT_S on construction; evaluation interpolates linearly. ``planned_cog(t)``
    is the quintic c_d(t) (horizontal), ``model_cog`` the COG the model reaches at each sample.
    """

    def __init__(
        self,
        geom: RobotGeometry,
        body_start: Array,
        feet_w_m: Array,
        held_in_body_m: dict[int, Array],
        payload: Payload | None,
        target_xy: Array,
        duration_s: float,
        gain_per_s: float,
    ) -> None:
        self.duration_s = float(duration_s)
        n = max(2, math.ceil(self.duration_s / COG_SHIFT_DT_S))
        self.times_s = np.linspace(0.0, self.duration_s, n + 1)
        body = np.array(body_start, dtype=float)
        R0 = yaw_rotation(float(body[3]))
        rigid = frozenset(held_in_body_m)
        feet = np.array(feet_w_m, dtype=float)

        def feet_at(p0: Array) -> Array:
            out = feet.copy()
            for leg, r in held_in_body_m.items():
                out[leg] = p0 + R0 @ r
            return out

        c0 = cog_with_payload(geom, body[:3], R0, feet_at(body[:3]), payload)
        self.start_cog_xy = c0[:2].copy()
        self.target_xy = np.asarray(target_xy, dtype=float)
        self._cog = Quintic.rest_to_rest(c0[:2], self.target_xy, self.duration_s)
        positions, velocities, model = [], [], []
        dt = self.times_s[1] - self.times_s[0]
        offset = np.zeros(3) if payload is None else R0 @ np.array(payload.offset_body_m)
        for t in self.times_s:
            p0 = body[:3]
            feet_now = feet_at(p0)
            c = cog_with_payload(geom, p0, R0, feet_now, payload)
            c_d, c_d_rate, _ = self._cog(t)
            wanted = np.zeros(3)
            wanted[:2] = c_d_rate + gain_per_s * (c_d - c[:2])
            v0 = body_velocity_for_cog(
                geom,
                p0,
                R0,
                body_ik(geom, p0, R0, feet_now),
                feet_now,
                np.zeros((N_LEGS, 3)),
                wanted,
                rigid_legs=rigid,
                payload_kg=0.0 if payload is None else payload.mass_kg,
                grip_legs=() if payload is None else payload.legs,
                grip_offset_w_m=offset,
                horizontal_only=True,
            )
            positions.append(body.copy())
            velocities.append(np.array([v0[0], v0[1], 0.0, 0.0]))
            model.append(c[:2])
            body = body + dt * velocities[-1]
        self._pos = np.array(positions)
        self._vel = np.array(velocities)
        self._vel[-1] = 0.0  # rest at the end (the quintic's rate is zero there; the residual is ~mm/s)
        self._acc = np.gradient(self._vel, self.times_s, axis=0)
        self.model_cog_xy = np.array(model)

    def __call__(self, t_s: float) -> tuple[Array, Array, Array]:
        t = min(max(t_s, 0.0), self.duration_s)
        k = min(int(t / (self.times_s[1] - self.times_s[0])), len(self.times_s) - 2)
        f = (t - self.times_s[k]) / (self.times_s[k + 1] - self.times_s[k])
        pos = (1 - f) * self._pos[k] + f * self._pos[k + 1]
        vel = (1 - f) * self._vel[k] + f * self._vel[k + 1]
        acc = (1 - f) * self._acc[k] + f * self._acc[k + 1]
        return pos, vel, acc

    def planned_cog(self, t_s: float) -> Array:
        """c_d(t) (2,) [m]: the planned COG ground projection."""
        return self._cog(t_s)[0]


def still_body(body_pos: Array, duration_s: float) -> Quintic:
    """A body at rest at (x, y, z, yaw) for ``duration_s``."""
    return Quintic.rest_to_rest(body_pos, body_pos, duration_s)


# --- refusal ---------------------------------------------------------------------------------------


def take_up_target(
    geom: RobotGeometry, body_pos: Array, feet_w_m: Array, payload: Payload, lift_m: float, margin_m: float
) -> tuple[Array | None, Array, dict[int, Array]]:
    """(COG target (2,) or None, COG now with the load lifted (3,), held feet in the body frame after the lift).

    The target is the point ``margin_m`` inside the polygon of the feet that stay down nearest to the
    COG the robot would have with the load lifted where it stands.
    """
    R0 = yaw_rotation(float(body_pos[3]))
    p0 = np.asarray(body_pos[:3], dtype=float)
    feet = np.asarray(feet_w_m, dtype=float)
    held = hold_pose(geom, p0, R0, feet, payload.legs, lift_m)
    lifted = feet.copy()
    for leg, r in held.items():
        lifted[leg] = p0 + R0 @ r
    c_lifted = cog_with_payload(geom, p0, R0, lifted, payload)
    supports = frozenset(range(N_LEGS)) - set(payload.legs)
    return cog_target(feet[:, :2], supports, c_lifted[:2], margin_m), c_lifted, held


def hold_pose(
    geom: RobotGeometry, p0: Array, R0: Array, feet_w_m: Array, legs: tuple[int, ...], lift_m: float
) -> dict[int, Array]:
    """Held feet in the body frame: the feet as they stand now, all moved by one vector (the load is rigid)
    toward their nominal footholds and ``lift_m`` up."""
    in_body = (np.asarray(feet_w_m, dtype=float)[list(legs)] - p0) @ R0
    goal = geom.nominal_feet_in_body[list(legs)] + [0.0, 0.0, lift_m]
    shift = (goal - in_body).mean(axis=0)
    return {leg: in_body[k] + shift for k, leg in enumerate(legs)}


def carry_refusal(
    geom: RobotGeometry,
    gait: Gait,
    *,
    current_gait: Gait,
    body_pos_w_m: Array,
    body_yaw_rad: float,
    body_speed_mps: float,
    swinging: bool,
    body_rpy_rad: Array,
    feet_w_m: Array,
    margin: float | None,
    config: CarryConfig,
    stroke_margin_m: float = 0.008,
    on_stairs: bool = False,
) -> str | None:
    """Why the robot cannot take up a load for ``gait`` now, or None. Pure (no state): a planner, the
    controller or another gait (stairs) can ask it.

    Refused: another carrying gait is active (put the load down first), the robot stands on stairs
    (``on_stairs``: feet on different treads or the body pitched), the robot is moving or a foot
    swings, the body is tilted or the feet are not on level ground, the measured margin is low, or
    lifting the held legs would leave the COG (with the load) outside the polygon of the remaining feet
    by less than the margin, even after a reachable body shift.
    """
    if gait not in CARRY_GAITS or gait == current_gait:
        return None
    if current_gait in CARRY_GAITS:
        return f"already carrying ({current_gait.value}): put the load down first"
    if on_stairs:  # first: stopping would not help
        return "robot is on stairs (feet on different treads or the body pitched): leave the stairs first"
    if swinging or body_speed_mps > config.rest_speed_mps:
        return f"robot is moving ({body_speed_mps:.2f} m/s{', a foot swings' if swinging else ''}): stop first"
    tilt = math.degrees(max(abs(float(body_rpy_rad[0])), abs(float(body_rpy_rad[1]))))
    if tilt > config.tilt_limit_deg:
        return f"body tilted {tilt:.1f} deg (more than {config.tilt_limit_deg:.1f}): not on level ground"
    feet = np.asarray(feet_w_m, dtype=float)
    spread = float(np.ptp(feet[:, 2]))
    if spread > config.level_tolerance_m:
        return f"feet heights differ by {spread:.3f} m (more than {config.level_tolerance_m:.3f}): not level"
    if margin is None or margin < config.min_margin:
        shown = "unknown" if margin is None else f"{margin:.2f}"
        return f"stability margin {shown} is below {config.min_margin:.2f}"
    payload = payload_for(gait, config)
    body = np.array([*np.asarray(body_pos_w_m, dtype=float)[:3], float(body_yaw_rad)])
    target, c_lifted, held = take_up_target(geom, body, feet, payload, config.hold_lift_m, config.take_up_margin_m)
    legs = ", ".join(str(leg + 1) for leg in payload.legs)
    if target is None:
        return f"the feet left down when legs {legs} lift enclose no point {config.take_up_margin_m:.2f} m inside"
    # body shift for the COG shift (to first order the COG moves with the body; the legs lag, see cog_motion)
    R0 = yaw_rotation(float(body_yaw_rad))
    p_end = body[:3].copy()
    p_end[:2] += 1.3 * (target - c_lifted[:2])
    end_feet = feet.copy()
    for leg, r in held.items():
        end_feet[leg] = p_end + R0 @ r
    margins = limit_margins(body_ik(geom, p_end, R0, end_feet))
    if not (margins[:, :3].min() >= stroke_margin_m and margins[:, 3:].min() >= 0.0):  # NaN: out of reach
        shift = float(np.hypot(*(target - c_lifted[:2])))
        return f"lifting legs {legs} needs a {shift:.2f} m COG shift the legs cannot reach"
    return None


# --- the carrying planner --------------------------------------------------------------------------
