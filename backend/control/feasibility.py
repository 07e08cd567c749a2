"""Feasibility of a planned step: leg workspace with margins and actuator rates against the screw speed.

The planner samples a candidate step (body quintic and swing trajectories, the
other feet fixed) at a few instants and checks every foot against the leg
workspace (stroke and cone limits, each with a safety margin) and every
actuator rate (eq 3 solved, eq 7 for support feet) against the screw speed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from backend.control.trajectory import Quintic, Trajectory
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.kinematics import actuator_rates, feet_in_leg_frames
from robot_model.leg import LIMIT_NAMES, leg_ik, limit_margins
from robot_model.rotations import Array, rot_y_batch


def yaw_rotation(yaw_rad: Array | float) -> Array:
    """Rz(yaw), (..., 3, 3)."""
    if isinstance(yaw_rad, float):
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1), np.stack([zero, zero, one], -1)], -2)


def sample_motion(
    body: Quintic, swings: Mapping[int, Trajectory], feet_w_m: Array, t_s: float
) -> tuple[Array, Array, Array, Array]:
    """Body (x, y, z, yaw) position and rate, feet (6, 3) and their velocities at ``t_s`` into a step;
    feet without a trajectory stay at ``feet_w_m``. Through the trajectories' compiled ``write`` where
    they have one (any other callable of the same contract is called)."""
    if isinstance(body, Quintic):
        state = np.empty((3, body.coeffs.shape[1]))
        body.write(t_s, state)
        pos, vel = state[0], state[1]
    else:
        pos, vel, _ = body(t_s)
    feet = np.array(feet_w_m, dtype=float)
    feet_vel = np.zeros((N_LEGS, 3))
    for leg, swing in swings.items():
        write = getattr(swing, "write", None)
        if write is None:
            feet[leg], feet_vel[leg] = swing(t_s)
        else:
            write(t_s, feet[leg], feet_vel[leg])
    return pos, vel, feet, feet_vel


def check_motion(
    geom: RobotGeometry,
    body: Quintic,
    swings: Mapping[int, Trajectory],
    feet_w_m: Array,
    duration_s: float,
    *,
    samples: int,
    stroke_margin_m: float,
    cone_margin_deg: float,
    pitch: Quintic | None = None,
) -> tuple[str | None, float]:
    """(violated limit or None, worst actuator speed / screw speed) over ``samples`` instants of a step;
    ``pitch``: the body's rpy pitch over the step (R0 = Rz(yaw) Ry(pitch)), None for a level body."""
    times = np.linspace(0.0, duration_s, samples)
    states = [sample_motion(body, swings, feet_w_m, t) for t in times]
    body_pos = np.array([s[0] for s in states])
    body_vel = np.array([s[1] for s in states])
    feet = np.array([s[2] for s in states])
    feet_vel = np.array([s[3] for s in states])
    rot = yaw_rotation(body_pos[:, 3])
    w0 = np.zeros((len(times), 3))
    w0[:, 2] = body_vel[:, 3]
    if pitch is not None:
        pitch_states = [pitch(t) for t in times]
        angle = np.array([float(p[0]) for p, _, _ in pitch_states])
        rate = np.array([float(v[0]) for _, v, _ in pitch_states])
        w0 = w0 + rot[:, :, 1] * rate[:, None]  # about the yawed body y
        rot = rot @ rot_y_batch(angle)
    p0 = body_pos[:, :3]
    pose = leg_ik(feet_in_leg_frames(geom, p0, rot, feet), geom.leg)
    margins = limit_margins(pose)
    needed = np.concatenate([np.full(3, stroke_margin_m), np.full(5, math.radians(cone_margin_deg))])
    short = margins - needed
    # A limit already inside its safety margin at the start (after a push, say) may stay there but
    # must not get worse; every other limit keeps its margin. So a tight stance can always step out.
    allowed = np.minimum(short[0], 0.0) - 1e-9
    excess = short - allowed
    if excess.min() < 0.0:
        _, leg, limit = np.unravel_index(int(np.argmin(excess)), excess.shape)
        return f"leg {leg + 1} {LIMIT_NAMES[limit]}", math.inf
    rates = actuator_rates(geom, p0, rot, pose, body_vel[:, :3], w0, feet, feet_vel)
    return None, float(np.abs(rates).max()) / geom.leg.screw_speed_mps
