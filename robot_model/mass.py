"""Mass model: the whole robot's centre of gravity and its Jacobian (paper eqs 10-16).

c = sum_k m_k c_k / M over the body (shell, LIDAR head) and the six parts of
every leg (UP cylinder, thigh with foot, two UPS cylinders, two UPS rods).
With body twist (v0, w0) (world frame, w0 about p0) and actuator rates q', the
COG moves as

    c' = v0 + w0 x (c - p0) + sum_i (1/M) R0 R_Ci G_i B_i^-1 q_i'

where G_i = sum_k m_k d c_k / d theta_i and B_i = d lengths / d theta_i in the
leg frame (theta = alpha, beta, l1 as in robot_model.leg). The COG Jacobian
J_c (3, 24) stacks [I, -S(c - p0), (1/M) R0 R_Ci G_i B_i^-1 for each leg].
"""

from __future__ import annotations

import numpy as np

from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.leg import LegPose, leg_fk, leg_ik, theta_jacobians
from robot_model.rotations import Array, skew

_EX = np.array([1.0, 0.0, 0.0])


def leg_part_masses_kg(geom: RobotGeometry) -> Array:
    """Masses of the six parts of a leg (6,): UP cylinder, thigh, UPS cyl 2, 3, UPS rod 2, 3."""
    m = geom.leg_masses
    return np.array([m.up_cylinder_kg, m.thigh_kg, m.ups_cylinder_kg, m.ups_cylinder_kg, m.ups_rod_kg, m.ups_rod_kg])


def _thigh_point(pose: LegPose, p_local: Array, *, slides: bool) -> tuple[Array, Array]:
    """Leg-frame position (..., 3) and d/dtheta (..., 3, 3) of a point fixed to the UP chain.

    P = R_t (l1 e_x + p) for a thigh point (``slides``), P = R_t p for a point on
    the UP cylinder; dP/dalpha = e_y x P, dP/dbeta = R_t (e_z x local),
    dP/dl1 = R_t e_x (zero on the cylinder).
    """
    local = np.broadcast_to(np.asarray(p_local, dtype=float), pose.q_m.shape).copy()
    if slides:
        local[..., 0] += pose.l1_m
    R_t = pose.R_thigh
    point = (R_t @ local[..., None])[..., 0]
    # e_y x P and e_z x local written out (np.cross costs ~10x more on these small arrays)
    d_alpha = np.stack([point[..., 2], np.zeros_like(point[..., 0]), -point[..., 0]], axis=-1)
    ez_local = np.stack([-local[..., 1], local[..., 0], np.zeros_like(local[..., 0])], axis=-1)
    d_beta = (R_t @ ez_local[..., None])[..., 0]
    d_l1 = R_t[..., :, 0] if slides else np.zeros_like(point)
    return point, np.stack([d_alpha, d_beta, d_l1], axis=-1)


def leg_part_coms(pose: LegPose, geom: RobotGeometry) -> tuple[Array, Array]:
    """Part centres of mass in the leg frame (..., 6, 3) [m] and their d/dtheta (..., 6, 3, 3).

    Parts in the order of :func:`leg_part_masses_kg`. UPS parts lie on the limb
    axis u = (S - U) / l, whose derivative is du = (I - u u^T) dS / l.
    """
    m, leg = geom.leg_masses, geom.leg
    up, d_up = _thigh_point(pose, m.up_cylinder_com_from_u_m * _EX, slides=False)
    thigh, d_thigh = _thigh_point(pose, np.array(m.thigh_com_in_thigh_m), slides=True)
    coms, partials = [up, thigh], [d_up, d_thigh]
    cyl, rod, d_cyl, d_rod = [], [], [], []
    for k in range(2):
        s_point, d_s = _thigh_point(pose, leg.ups_s_in_thigh[k], slides=True)
        u = pose.limb_dirs[..., k, :]
        proj = np.eye(3) - u[..., :, None] * u[..., None, :]
        d_u = proj @ d_s / pose.limb_lengths_m[..., k, None, None]
        cyl.append(leg.ups_u_in_leg[k] + m.ups_cylinder_com_from_u_m * u)
        rod.append(s_point - m.ups_rod_com_from_s_m * u)
        d_cyl.append(m.ups_cylinder_com_from_u_m * d_u)
        d_rod.append(d_s - m.ups_rod_com_from_s_m * d_u)
    coms += cyl + rod
    partials += d_cyl + d_rod
    return np.stack(coms, axis=-2), np.stack(partials, axis=-3)


def body_fixed_coms(geom: RobotGeometry) -> tuple[Array, Array]:
    """Masses (2,) and body-frame COMs (2, 3) of the parts rigid with the body: shell, LIDAR head."""
    b = geom.body
    return np.array([b.shell_kg, b.lidar_kg]), np.array([b.shell_com_in_body_m, b.lidar_mount_in_body_m])


def cog_world(geom: RobotGeometry, p0: Array, R0: Array, pose: LegPose) -> Array:
    """Eq (10): whole-robot centre of gravity in the world (3,) [m] for a six-leg LegPose."""
    masses = leg_part_masses_kg(geom)
    coms_leg, _ = leg_part_coms(pose, geom)  # (6, 6, 3)
    leg_first_moment = np.einsum("k,nkj->nj", masses, coms_leg)  # per leg, leg frame
    legs_body = masses.sum() * geom.hip_in_body + np.einsum("nij,nj->ni", geom.R_body_leg, leg_first_moment)
    fixed_m, fixed_c = body_fixed_coms(geom)
    first_moment_body = legs_body.sum(axis=0) + fixed_m @ fixed_c
    return np.asarray(p0, dtype=float) + R0 @ first_moment_body / geom.total_mass_kg


def cog_world_from_q(geom: RobotGeometry, p0: Array, R0: Array, q_m: Array, initial_feet_leg: Array) -> Array:
    """COG (3,) from actuator extensions (6, 3), through the leg FK."""
    return cog_world(geom, p0, R0, leg_ik(leg_fk(q_m, geom.leg, initial_feet_leg), geom.leg))


def cog_jacobian(geom: RobotGeometry, p0: Array, R0: Array, pose: LegPose) -> Array:
    """COG Jacobian (3, 6 + 18): columns body velocity (3), body angular velocity (3, world), q' (18).

    c' = J_c [v0; w0; q'_1; ...; q'_6], see the module docstring.
    """
    masses = leg_part_masses_kg(geom)
    _, partials = leg_part_coms(pose, geom)
    g = np.einsum("k,nkij->nij", masses, partials)  # (6, 3, 3)
    _, b = theta_jacobians(pose)
    dc_dq = R0 @ geom.R_body_leg @ g @ np.linalg.inv(b) / geom.total_mass_kg  # (6, 3, 3)
    c = cog_world(geom, p0, R0, pose)
    jac = np.empty((3, 6 + 3 * N_LEGS))
    jac[:, :3] = np.eye(3)
    jac[:, 3:6] = -skew(c - p0)
    jac[:, 6:] = dc_dq.transpose(1, 0, 2).reshape(3, 3 * N_LEGS)
    return jac
