"""Whole-body kinematics, paper eqs (1)-(7), vectorised over the six legs.

Body pose x0 = (p0, R0) in the world; leg i has hip offset b_i and leg-frame
rotation R_Ci in the body frame, leg Jacobian J_i in its leg frame and
Jbar_i = R0 R_Ci J_i.

    (1) p_i = p0 + R0 (b_i + R_Ci f_i(q_i))
    (3) p_i' = p0' + w0 x (p_i - p0) + Jbar_i q_i'
    (7) support leg (p_i' = 0): q_i' = Jbar_i^-1 (-p0' + S(p_i - p0) w0)

Shapes: p0 (3,), R0 (3, 3), q (6, 3) actuator extensions [m], feet (6, 3) [m].
"""

from __future__ import annotations

import numpy as np

from robot_model.geometry import LEG_NAMES, N_LEGS, RobotGeometry
from robot_model.kernels import constants_of, fk_feet_leg, raise_for_status
from robot_model.leg import (
    LegPose,
    WorkspaceError,
    leg_ik,
    leg_jacobian,
    leg_jacobian_inverse,
    workspace_violations,
)
from robot_model.rotations import Array, skew

FK_TOL_M = 1e-12  # as robot_model.leg.leg_fk
FK_MAX_ITER = 30


def feet_in_leg_frames(geom: RobotGeometry, p0: Array, R0: Array, feet_w: Array) -> Array:
    """Foot positions (..., 6, 3) world -> each leg's own frame: R_Ci^T (R0^T (p_i - p0) - b_i).

    Batched body poses broadcast: p0 (..., 3), R0 (..., 3, 3).
    """
    R_leg_world = geom.R_leg_body @ np.swapaxes(R0, -1, -2)[..., None, :, :]  # (..., 6, 3, 3)
    rel = np.asarray(feet_w, dtype=float) - np.asarray(p0, dtype=float)[..., None, :]
    return (R_leg_world @ rel[..., None])[..., 0] - geom.hip_in_leg


def feet_from_leg_frames(geom: RobotGeometry, p0: Array, R0: Array, feet_leg: Array) -> Array:
    """Eq (1): leg-frame foot positions (6, 3) -> world, p0 + R0 (b_i + R_Ci f_i)."""
    feet_b = geom.hip_in_body + (geom.R_body_leg @ np.asarray(feet_leg, dtype=float)[..., None])[..., 0]
    return p0 + feet_b @ R0.T


def body_ik(geom: RobotGeometry, p0: Array, R0: Array, feet_w: Array) -> LegPose:
    """Inverse kinematics of the whole robot: body pose and world feet -> six LegPoses (batched)."""
    return leg_ik(feet_in_leg_frames(geom, p0, R0, feet_w), geom.leg)


def body_fk(geom: RobotGeometry, p0: Array, R0: Array, q_m: Array, initial_feet_leg: Array | None = None) -> Array:
    """Eq (1) with the leg FK: actuator extensions (6, 3) -> world foot positions (6, 3).

    The leg FK is :func:`robot_model.leg.leg_fk`'s Newton iteration, compiled
    (:func:`robot_model.kernels.fk_feet_leg`); raises like it.
    """
    q = np.asarray(q_m, dtype=float)
    if q.shape != (N_LEGS, 3):
        raise ValueError(f"actuator extensions need shape ({N_LEGS}, 3), got {q.shape}")
    guess = nominal_feet_in_leg_frames(geom) if initial_feet_leg is None else np.asarray(initial_feet_leg, float)
    feet_leg = np.empty((N_LEGS, 3))
    status = fk_feet_leg(q, np.broadcast_to(guess, q.shape), constants_of(geom.leg), FK_TOL_M, FK_MAX_ITER, feet_leg)
    raise_for_status(status, "actuator extensions")
    return feet_from_leg_frames(geom, p0, R0, feet_leg)


def nominal_feet_in_leg_frames(geom: RobotGeometry) -> Array:
    """Nominal stance feet in each leg's frame (6, 3) [m]."""
    return feet_in_leg_frames(geom, np.zeros(3), np.eye(3), geom.nominal_feet_in_body)


def nominal_stance_q(geom: RobotGeometry) -> Array:
    """Actuator extensions of the nominal stance (6, 3) [m]."""
    return leg_ik(nominal_feet_in_leg_frames(geom), geom.leg).q_m


def jbar(geom: RobotGeometry, R0: Array, pose: LegPose) -> Array:
    """Jbar_i = R0 R_Ci J_i: world foot velocity per actuator velocity, (6, 3, 3)."""
    return R0 @ geom.R_body_leg @ leg_jacobian(pose)


def jbar_inverse(geom: RobotGeometry, R0: Array, pose: LegPose) -> Array:
    """Jbar_i^-1 = J_i^-1 R_Ci^T R0^T, (..., 6, 3, 3); R0 (..., 3, 3) broadcasts over a batch of poses."""
    return leg_jacobian_inverse(pose) @ geom.R_leg_body @ np.swapaxes(R0, -1, -2)[..., None, :, :]


def actuator_rates(
    geom: RobotGeometry, p0: Array, R0: Array, pose: LegPose, v0: Array, w0: Array, feet_w: Array, feet_vel_w: Array
) -> Array:
    """Eq (3) solved for q': Jbar_i^-1 (p_i' - v0 - w0 x (p_i - p0)), (..., 6, 3).

    A support foot (p_i' = 0) gives eq (7). Batched over body poses like feet_in_leg_frames.
    """
    lever = np.asarray(feet_w, dtype=float) - np.asarray(p0, dtype=float)[..., None, :]
    rel_vel = np.asarray(feet_vel_w, dtype=float) - np.asarray(v0, dtype=float)[..., None, :]
    w0 = np.asarray(w0, dtype=float)
    if w0.ndim == 1:  # one body pose: w0 x lever as one small matmul
        rel_vel = rel_vel - lever @ skew_matrix(w0).T
    else:
        rel_vel = rel_vel - cross(w0[..., None, :], lever)
    return (jbar_inverse(geom, R0, pose) @ rel_vel[..., None])[..., 0]


def skew_matrix(w: Array) -> Array:
    """S(w) (3, 3) of one vector, built directly (rotations.skew broadcasts but costs more)."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def cross(a: Array, b: Array) -> Array:
    """a x b over the last axis, broadcasting (np.cross costs ~10x more on small arrays); two vectors (3,)
    on plain floats."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.ndim == 1 and b.ndim == 1:
        (ax, ay, az), (bx, by, bz) = a.tolist(), b.tolist()
        return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def foot_velocities(
    geom: RobotGeometry, p0: Array, R0: Array, pose: LegPose, v0: Array, w0: Array, q_dot: Array
) -> Array:
    """Eq (3)/(5): world foot velocities (6, 3) from body twist (v0, w0 world) and actuator rates (6, 3)."""
    feet_w = feet_from_leg_frames(geom, p0, R0, pose.foot_m)
    lever = feet_w - p0
    return v0 + cross(w0, lever) + np.einsum("nij,nj->ni", jbar(geom, R0, pose), q_dot)


def support_leg_rates(geom: RobotGeometry, p0: Array, R0: Array, feet_w: Array, v0: Array, w0: Array) -> Array:
    """Eq (7): actuator rates (6, 3) that keep every foot fixed while the body moves with (v0, w0).

    q_i' = Jbar_i^-1 (-p0' + S(p_i - p0) w0).
    """
    pose = body_ik(geom, p0, R0, feet_w)
    lever = np.asarray(feet_w, dtype=float) - p0
    rhs = -np.asarray(v0, dtype=float) + np.einsum("nij,j->ni", skew(lever), np.asarray(w0, dtype=float))
    return np.einsum("nij,nj->ni", jbar_inverse(geom, R0, pose), rhs)


def check_reachable(geom: RobotGeometry, pose: LegPose) -> None:
    """Raise WorkspaceError naming each leg (1..6) and limit that a six-leg pose violates."""
    problems = []
    for i in range(N_LEGS):
        problems += [f"leg {i + 1} ({LEG_NAMES[i]}): {m}" for m in workspace_violations(pose.take(i))]
    if problems:
        raise WorkspaceError("unreachable: " + "; ".join(problems))
