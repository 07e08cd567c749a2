"""COG motion: the body velocity that makes the centre of gravity follow a planned velocity (eqs 10-16).

With the body twist (v0, w0) and the actuator rates q', the COG moves as

    c' = v0 + w0 x (c - p0) + sum_i D_i q_i'                      (mass model, robot_model.mass)

with D_i the COG Jacobian block of leg i. Every leg's rates follow from the
body twist and its foot velocity (eq 3 solved for q_i'; a support foot has
p_i' = 0, eq 7):

    q_i' = Jbar_i^-1 (p_i' - v0 - w0 x (p_i - p0))

Substituting, with K = sum_i D_i Jbar_i^-1 (3 x 3):

    c' = (I - K) v0 + w0 x (c - p0) + sum_i D_i Jbar_i^-1 (p_i' - w0 x (p_i - p0))

so for a planned COG velocity c'_d, a body angular velocity w0 and the swing
feet's planned velocities, the body velocity is

    v0 = (I - K)^-1 (c'_d - w0 x (c - p0) - sum_i D_i Jbar_i^-1 (p_i' - w0 x (p_i - p0)))

and the joint motion then follows from eq (3)/(7) as usual. K is small (the
legs are 46 % of the mass, but a support leg's parts move back as the body
moves forward), so I - K is well conditioned over the workspace.

Carrying (paper 4.1.2) adds two things. Legs that hold an object rigid with
the body (``rigid_legs``) have q_i' = 0: their feet move with the body and
they drop out of K. A payload of mass m_p gripped at g = mean of the
``grip_legs`` feet + R0 o (o fixed in the body) moves as
g' = mean_i p_i' + w0 x R0 o, and the system COG is
c_s = (M c + m_p g) / (M + m_p), so with G = (fraction of rigid grip legs) I:

    c_s' = [M (I - K) + m_p G] v0 / (M + m_p) + (terms without v0)

which is solved for v0 the same way. ``horizontal_only`` solves the two
horizontal rows with v0_z = 0 (the body keeps its height; the COG's ground
projection is what the stability margin needs).
"""

from __future__ import annotations

import numpy as np

from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.kinematics import body_ik, cross, jbar_inverse
from robot_model.leg import LegPose
from robot_model.mass import cog_jacobian, cog_world
from robot_model.rotations import Array


def body_velocity_for_cog(
    geom: RobotGeometry,
    p0: Array,
    R0: Array,
    pose: LegPose,
    feet_w_m: Array,
    feet_vel_w_mps: Array,
    cog_vel_w_mps: Array,
    angvel_w_rad_s: Array | None = None,
    *,
    rigid_legs: frozenset[int] = frozenset(),
    payload_kg: float = 0.0,
    grip_legs: tuple[int, ...] = (),
    grip_offset_w_m: Array | None = None,
    horizontal_only: bool = False,
) -> Array:
    """Body velocity v0 (3,) [m/s] that gives the COG the velocity ``cog_vel_w_mps`` (see module docstring).

    ``pose`` is the legs' pose at the body pose (p0, R0) with the feet at ``feet_w_m`` (6, 3);
    ``feet_vel_w_mps`` (6, 3) is zero for support feet (rows of ``rigid_legs`` are ignored: those
    feet move with the body). With a payload, ``cog_vel_w_mps`` is the velocity of the COG of
    robot and payload; ``grip_offset_w_m`` is R0 o.
    """
    w0 = np.zeros(3) if angvel_w_rad_s is None else np.asarray(angvel_w_rad_s, dtype=float)
    jac = cog_jacobian(geom, p0, R0, pose)
    d = jac[:, 6:].reshape(3, N_LEGS, 3).transpose(1, 0, 2)  # (6, 3, 3) per leg
    d_jinv = d @ jbar_inverse(geom, R0, pose)  # D_i Jbar_i^-1
    free = np.array([leg not in rigid_legs for leg in range(N_LEGS)])
    k = d_jinv[free].sum(axis=0)
    relative = np.asarray(feet_w_m, dtype=float) - p0
    feet_vel = np.asarray(feet_vel_w_mps, dtype=float)
    foot_terms = feet_vel - cross(np.broadcast_to(w0, relative.shape), relative)
    c = cog_world(geom, p0, R0, pose)
    # robot COG: c' = (I - K) v0 + b_robot
    b_robot = cross(w0, c - p0) + np.einsum("nij,nj->i", d_jinv[free], foot_terms[free])
    a = np.eye(3) - k
    b = b_robot
    if payload_kg > 0.0:
        m_r, m_p = geom.total_mass_kg, float(payload_kg)
        offset = np.zeros(3) if grip_offset_w_m is None else np.asarray(grip_offset_w_m, dtype=float)
        legs = list(grip_legs)
        rigid = [leg for leg in legs if leg in rigid_legs]
        g_matrix = len(rigid) / len(legs) * np.eye(3)
        b_grip = cross(w0, offset) + sum(
            (cross(w0, relative[leg]) if leg in rigid_legs else feet_vel[leg] for leg in legs), np.zeros(3)
        ) / len(legs)
        a = (m_r * a + m_p * g_matrix) / (m_r + m_p)
        b = (m_r * b_robot + m_p * b_grip) / (m_r + m_p)
    rhs = np.asarray(cog_vel_w_mps, dtype=float) - b
    if horizontal_only:
        v = np.zeros(3)
        v[:2] = np.linalg.solve(a[:2, :2], rhs[:2])
        return v
    return np.linalg.solve(a, rhs)


def cog_of_stance(geom: RobotGeometry, p0: Array, R0: Array, feet_w_m: Array) -> Array:
    """COG (3,) [m] with the body at (p0, R0) and the feet at ``feet_w_m`` (IK for the legs)."""
    return cog_world(geom, p0, R0, body_ik(geom, p0, R0, feet_w_m))
