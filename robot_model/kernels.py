"""Compiled six-leg kinematics for the servo tick: the math of robot_model/leg.py and kinematics.py on scalars.

The numpy functions of leg.py and kinematics.py are the readable definitions
(and return :class:`LegPose` for everything else); these kernels compute the
same quantities for the six legs in one call with no temporary arrays, for the
2 ms tick (tests/test_kernels.py checks them against the numpy functions):

- :func:`ik_rates` = ``body_ik(...).q_m`` and ``actuator_rates`` (eqs 1, 3, 7);
- :func:`fk_feet_leg` = ``leg_fk`` for six legs (Newton on the closed-form IK);
- :func:`place_feet`: feet relative to one body pose carried to another (a quaternion);
- :func:`cog_of_feet` = ``mass.cog_world(body_ik(...))`` (eq 10).

Geometry goes in as :func:`leg_constants` (one float array) plus the robot's
R_leg_body (6, 3, 3) and hip_in_leg (6, 3). Status codes: OK, NOT_FINITE (a
non-finite input), OUT_OF_WORKSPACE (the IK's domain left, or no convergence);
:func:`raise_for_status` turns them into the numpy functions' exceptions.

Compiled on import with explicit signatures and cached on disk (``cache=True``), so
no tick ever waits for the compiler.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba import types as nt

from robot_model.geometry import LegGeometry, RobotGeometry
from robot_model.leg import WorkspaceError
from robot_model.mass import body_fixed_coms
from robot_model.rotations import Array

OK, NOT_FINITE, OUT_OF_WORKSPACE = 0, 1, 2

# kernel argument types: inputs of any layout, read-only or not; outputs C-contiguous
IN1, IN2, IN3 = (nt.Array(nt.float64, n, "A", readonly=True) for n in (1, 2, 3))
OUT1, OUT2 = nt.float64[::1], nt.float64[:, ::1]

# leg_constants layout
_SX, _SY, _UP_HOME, _UPS_HOME, _KY, _KZ, _UX, _UY, _UZ = 0, 1, 2, 3, 4, 6, 8, 10, 12
N_CONSTANTS = 14


def leg_constants(geom: LegGeometry) -> Array:
    """The leg geometry as the kernels take it (N_CONSTANTS,): foot in thigh (x, y), home lengths of the
    UP and UPS actuators, S2/S3 (y, z) in the thigh, U2/U3 (x, y, z) in the leg frame [m]."""
    s, u = geom.ups_s_in_thigh, geom.ups_u_in_leg
    return np.array(
        [
            geom.foot_in_thigh[0],
            geom.foot_in_thigh[1],
            geom.up_home_length_m,
            geom.ups_home_length_m,
            *s[:, 1],
            *s[:, 2],
            *u[:, 0],
            *u[:, 1],
            *u[:, 2],
        ]
    )


@njit(cache=True, error_model="numpy")
def _thigh(fx: float, fy: float, fz: float, k: Array) -> tuple[int, float, float, float, float, float]:
    """leg_ik's closed form up to the thigh: (status, cos/sin alpha, cos/sin beta, l1)."""
    if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
        return NOT_FINITE, 0.0, 0.0, 0.0, 0.0, 0.0
    sx, sy = k[_SX], k[_SY]
    xz = math.hypot(fx, fz)
    r_sq = xz * xz + fy * fy
    radial_sq = r_sq - sy * sy
    if not (radial_sq > 0.0 and xz > 0.0):
        return OUT_OF_WORKSPACE, 0.0, 0.0, 0.0, 0.0, 0.0
    reach = math.sqrt(radial_sq)
    cb, sb = (xz * reach + fy * sy) / r_sq, (fy * reach - xz * sy) / r_sq
    return OK, fx / xz, -fz / xz, cb, sb, reach - sx


@njit(cache=True, error_model="numpy")
def _limb(
    k: Array, limb: int, ca: float, sa: float, cb: float, sb: float, l1: float
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """UPS limb ``limb`` (0, 1) of a leg pose: S in the leg frame, the unit vector U -> S, the limb's length,
    and w0, w1 (R_t's first rotation of the S point)."""
    ky, kz = k[_KY + limb], k[_KZ + limb]
    w0, w1 = cb * l1 - sb * ky, sb * l1 + cb * ky
    s_x, s_y, s_z = ca * w0 + sa * kz, w1, ca * kz - sa * w0
    d_x, d_y, d_z = s_x - k[_UX + limb], s_y - k[_UY + limb], s_z - k[_UZ + limb]
    length = math.sqrt(d_x * d_x + d_y * d_y + d_z * d_z)
    return s_x, s_y, s_z, d_x / length, d_y / length, d_z / length, length, w0, w1


@njit(nt.int64(nt.float64, nt.float64, nt.float64, IN1, OUT1, OUT2, OUT2), cache=True, error_model="numpy")
def leg_solve(fx: float, fy: float, fz: float, k: Array, q: Array, jinv: Array, jac: Array) -> int:
    """One leg, foot (fx, fy, fz) in its leg frame -> q (3,), J^-1 (3, 3) and J (3, 3), written in place.

    The closed form of robot_model.leg.leg_ik, leg_jacobian_inverse and leg_jacobian. Returns a status code.
    """
    status, ca, sa, cb, sb, l1 = _thigh(fx, fy, fz, k)
    if status != OK:
        return status
    sy = k[_SY]
    big_l = l1 + k[_SX]
    c = sb * sy - cb * big_l
    q[0] = l1 - k[_UP_HOME]
    b_alpha0 = b_beta0 = b_l10 = 0.0
    b_alpha1 = b_beta1 = b_l11 = 0.0
    for limb in range(2):
        s_x, _, s_z, u_x, u_y, u_z, length, w0, w1 = _limb(k, limb, ca, sa, cb, sb, l1)
        b_alpha = u_x * s_z - u_z * s_x
        b_beta = (u_z * sa - u_x * ca) * w1 + u_y * w0
        b_l1 = (u_x * ca - u_z * sa) * cb + u_y * sb
        q[1 + limb] = length - k[_UPS_HOME]
        if limb == 0:
            b_alpha0, b_beta0, b_l10 = b_alpha, b_beta, b_l1
        else:
            b_alpha1, b_beta1, b_l11 = b_alpha, b_beta, b_l1
    # J^-1: row r is R_t g_r, g_r = (b_r3, (b_r2 + sy b_r3) / L, b_r1 / c), row 0 of B being e_z
    gx0, gy0, gz0 = 1.0, sy / big_l, 0.0
    gx1, gy1, gz1 = b_l10, (b_beta0 + sy * b_l10) / big_l, b_alpha0 / c
    gx2, gy2, gz2 = b_l11, (b_beta1 + sy * b_l11) / big_l, b_alpha1 / c
    for r in range(3):
        vx = gx0 if r == 0 else gx1 if r == 1 else gx2
        vy = gy0 if r == 0 else gy1 if r == 1 else gy2
        vz = gz0 if r == 0 else gz1 if r == 1 else gz2
        w0 = cb * vx - sb * vy
        jinv[r, 0], jinv[r, 1], jinv[r, 2] = ca * w0 + sa * vz, sb * vx + cb * vy, ca * vz - sa * w0
    # J: column j is R_t (th3_j - sy th2_j, L th2_j, c th1_j), th = rows of B^-1
    p, s_, qq, t, rr, w = b_alpha0, b_alpha1, b_beta0, b_beta1, b_l10, b_l11
    inv_det = 1.0 / (p * t - qq * s_)
    for j in range(3):
        th1 = (qq * w - t * rr) * inv_det if j == 0 else (t * inv_det if j == 1 else -qq * inv_det)
        th2 = (s_ * rr - p * w) * inv_det if j == 0 else (-s_ * inv_det if j == 1 else p * inv_det)
        th3 = 1.0 if j == 0 else 0.0
        vx, vy, vz = th3 - sy * th2, big_l * th2, c * th1
        w0 = cb * vx - sb * vy
        jac[0, j], jac[1, j], jac[2, j] = ca * w0 + sa * vz, sb * vx + cb * vy, ca * vz - sa * w0
    if not (math.isfinite(q[1]) and math.isfinite(q[2]) and math.isfinite(inv_det) and math.isfinite(1.0 / c)):
        return OUT_OF_WORKSPACE
    return OK


@njit(nt.int64(IN1, IN2, IN2, IN1, IN1, IN2, IN3, IN2, IN1, OUT2, OUT2), cache=True, error_model="numpy")
def ik_rates(
    p0: Array,
    R0: Array,
    feet_w: Array,
    v0: Array,
    w0: Array,
    feet_vel_w: Array,
    R_leg_body: Array,
    hip_in_leg: Array,
    k: Array,
    q_out: Array,
    qd_out: Array,
) -> int:
    """Eq (1) inverted and eq (3) solved for q' for six legs: body pose (p0 (3,), R0 (3, 3)), twist (v0, w0,
    world), feet and their velocities (6, 3) world -> q (6, 3) [m] and q' (6, 3) [m/s], written in place.

    f_i = R_Ci^T (R0^T (p_i - p0) - b_i), q_i = IK(f_i), q_i' = J_i^-1 R_Ci^T R0^T (p_i' - v0 - w0 x (p_i - p0)).
    """
    jinv = np.empty((3, 3))
    jac = np.empty((3, 3))
    rlw = np.empty((3, 3))
    for i in range(feet_w.shape[0]):
        for a in range(3):  # R_leg_world = R_leg_body R0^T
            for b in range(3):
                rlw[a, b] = (
                    R_leg_body[i, a, 0] * R0[b, 0] + R_leg_body[i, a, 1] * R0[b, 1] + R_leg_body[i, a, 2] * R0[b, 2]
                )
        rx, ry, rz = feet_w[i, 0] - p0[0], feet_w[i, 1] - p0[1], feet_w[i, 2] - p0[2]
        fx = rlw[0, 0] * rx + rlw[0, 1] * ry + rlw[0, 2] * rz - hip_in_leg[i, 0]
        fy = rlw[1, 0] * rx + rlw[1, 1] * ry + rlw[1, 2] * rz - hip_in_leg[i, 1]
        fz = rlw[2, 0] * rx + rlw[2, 1] * ry + rlw[2, 2] * rz - hip_in_leg[i, 2]
        status = leg_solve(fx, fy, fz, k, q_out[i], jinv, jac)
        if status != OK:
            return status
        vx = feet_vel_w[i, 0] - v0[0] - (w0[1] * rz - w0[2] * ry)
        vy = feet_vel_w[i, 1] - v0[1] - (w0[2] * rx - w0[0] * rz)
        vz = feet_vel_w[i, 2] - v0[2] - (w0[0] * ry - w0[1] * rx)
        lx = rlw[0, 0] * vx + rlw[0, 1] * vy + rlw[0, 2] * vz
        ly = rlw[1, 0] * vx + rlw[1, 1] * vy + rlw[1, 2] * vz
        lz = rlw[2, 0] * vx + rlw[2, 1] * vy + rlw[2, 2] * vz
        for r in range(3):
            qd_out[i, r] = jinv[r, 0] * lx + jinv[r, 1] * ly + jinv[r, 2] * lz
    return OK


@njit(nt.int64(IN2, IN2, IN1, nt.float64, nt.int64, OUT2), cache=True, error_model="numpy")
def fk_feet_leg(q_m: Array, initial_feet_leg: Array, k: Array, tol_m: float, max_iter: int, feet_out: Array) -> int:
    """Leg FK for n legs: extensions q (n, 3) -> feet (n, 3) in the leg frames, Newton from ``initial_feet_leg``:
    foot <- foot - J(foot) (q(foot) - q) until every |residual| < tol_m. Returns a status code."""
    q = np.empty(3)
    jinv = np.empty((3, 3))
    jac = np.empty((3, 3))
    for i in range(q_m.shape[0]):
        if not (math.isfinite(q_m[i, 0]) and math.isfinite(q_m[i, 1]) and math.isfinite(q_m[i, 2])):
            return NOT_FINITE
        fx, fy, fz = initial_feet_leg[i, 0], initial_feet_leg[i, 1], initial_feet_leg[i, 2]
        converged = False
        for _ in range(max_iter):
            if leg_solve(fx, fy, fz, k, q, jinv, jac) != OK:
                break
            e0, e1, e2 = q[0] - q_m[i, 0], q[1] - q_m[i, 1], q[2] - q_m[i, 2]
            if max(abs(e0), abs(e1), abs(e2)) < tol_m:
                converged = True
                break
            fx -= jac[0, 0] * e0 + jac[0, 1] * e1 + jac[0, 2] * e2
            fy -= jac[1, 0] * e0 + jac[1, 1] * e1 + jac[1, 2] * e2
            fz -= jac[2, 0] * e0 + jac[2, 1] * e1 + jac[2, 2] * e2
        if not converged:
            return OUT_OF_WORKSPACE
        feet_out[i, 0], feet_out[i, 1], feet_out[i, 2] = fx, fy, fz
    return OK


@njit(nt.void(IN1, IN1, IN2, IN1, IN2, OUT2), cache=True, error_model="numpy")
def place_feet(
    body_pos_w_m: Array, body_quat_wxyz: Array, feet_w_m: Array, ref_pos_w_m: Array, ref_rot_w: Array, out: Array
) -> None:
    """Feet (n, 3) given relative to a reference body pose (ref_pos, ref_rot), placed at another body pose
    (position, unit quaternion w x y z, normalised here): out_i = p + R(q) ref_rot^T (f_i - ref_pos)."""
    w, x, y, z = body_quat_wxyz[0], body_quat_wxyz[1], body_quat_wxyz[2], body_quat_wxyz[3]
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    for i in range(feet_w_m.shape[0]):
        dx, dy, dz = feet_w_m[i, 0] - ref_pos_w_m[0], feet_w_m[i, 1] - ref_pos_w_m[1], feet_w_m[i, 2] - ref_pos_w_m[2]
        bx = ref_rot_w[0, 0] * dx + ref_rot_w[1, 0] * dy + ref_rot_w[2, 0] * dz
        by = ref_rot_w[0, 1] * dx + ref_rot_w[1, 1] * dy + ref_rot_w[2, 1] * dz
        bz = ref_rot_w[0, 2] * dx + ref_rot_w[1, 2] * dy + ref_rot_w[2, 2] * dz
        for a in range(3):
            out[i, a] = body_pos_w_m[a] + R[a, 0] * bx + R[a, 1] * by + R[a, 2] * bz


@njit(nt.int64(IN1, IN2, IN2, IN3, IN2, IN3, IN2, IN1, IN1, OUT1), cache=True, error_model="numpy")
def cog_of_feet(
    p0: Array,
    R0: Array,
    feet_w: Array,
    R_leg_body: Array,
    hip_in_leg: Array,
    R_body_leg: Array,
    hip_in_body: Array,
    k: Array,
    mc: Array,
    out: Array,
) -> int:
    """Eq (10) with the legs by IK to world feet (6, 3): the whole robot's COG (3,) [m] into ``out``, as
    robot_model.mass.cog_world(body_ik(...)). ``mc``: :func:`mass_constants`. Returns a status code."""
    m_up, m_thigh, m_cyl, m_rod = mc[0], mc[1], mc[2], mc[3]
    d_up, tx, ty, tz, d_cyl, d_rod = mc[4], mc[5], mc[6], mc[7], mc[8], mc[9]
    leg_mass = m_up + m_thigh + 2.0 * (m_cyl + m_rod)
    bx, by, bz = mc[10], mc[11], mc[12]  # first moment about the body origin, body frame [kg m]
    for i in range(feet_w.shape[0]):
        rx, ry, rz = feet_w[i, 0] - p0[0], feet_w[i, 1] - p0[1], feet_w[i, 2] - p0[2]
        f = np.empty(3)
        for a in range(3):  # R_Ci^T (R0^T r - b_i)
            acc = 0.0
            for b in range(3):
                acc += R_leg_body[i, a, b] * (R0[0, b] * rx + R0[1, b] * ry + R0[2, b] * rz)
            f[a] = acc - hip_in_leg[i, a]
        status, ca, sa, cb, sb, l1 = _thigh(f[0], f[1], f[2], k)
        if status != OK:
            return status
        # R_t v = Ry(alpha) Rz(beta) v for the UP cylinder's COM (d_up e_x) and the thigh's (l1 e_x + t)
        mx = m_up * ca * cb * d_up
        my = m_up * sb * d_up
        mz = -m_up * sa * cb * d_up
        vx, vy, vz = l1 + tx, ty, tz
        w0 = cb * vx - sb * vy
        mx += m_thigh * (ca * w0 + sa * vz)
        my += m_thigh * (sb * vx + cb * vy)
        mz += m_thigh * (ca * vz - sa * w0)
        for limb in range(2):
            s_x, s_y, s_z, u_x, u_y, u_z, _, _, _ = _limb(k, limb, ca, sa, cb, sb, l1)
            mx += m_cyl * (k[_UX + limb] + d_cyl * u_x) + m_rod * (s_x - d_rod * u_x)
            my += m_cyl * (k[_UY + limb] + d_cyl * u_y) + m_rod * (s_y - d_rod * u_y)
            mz += m_cyl * (k[_UZ + limb] + d_cyl * u_z) + m_rod * (s_z - d_rod * u_z)
        bx += (
            leg_mass * hip_in_body[i, 0]
            + R_body_leg[i, 0, 0] * mx
            + R_body_leg[i, 0, 1] * my
            + R_body_leg[i, 0, 2] * mz
        )
        by += (
            leg_mass * hip_in_body[i, 1]
            + R_body_leg[i, 1, 0] * mx
            + R_body_leg[i, 1, 1] * my
            + R_body_leg[i, 1, 2] * mz
        )
        bz += (
            leg_mass * hip_in_body[i, 2]
            + R_body_leg[i, 2, 0] * mx
            + R_body_leg[i, 2, 1] * my
            + R_body_leg[i, 2, 2] * mz
        )
    total = mc[13]
    for a in range(3):
        out[a] = p0[a] + (R0[a, 0] * bx + R0[a, 1] * by + R0[a, 2] * bz) / total
    return OK


@njit(nt.boolean(OUT2, nt.float64), cache=True, error_model="numpy")
def clip_to_stroke(q_m: Array, stroke_m: float) -> bool:
    """Clip extensions (n, 3) to [0, stroke] in place; whether any had to be."""
    clipped = False
    for i in range(q_m.shape[0]):
        for j in range(q_m.shape[1]):
            if not (0.0 <= q_m[i, j] <= stroke_m):
                q_m[i, j] = min(max(q_m[i, j], 0.0), stroke_m)
                clipped = True
    return clipped


def mass_constants(geom: RobotGeometry) -> Array:
    """The mass model as :func:`cog_of_feet` takes it (14,): part masses of a leg (UP cylinder, thigh, UPS
    cylinder, UPS rod) [kg]; the UP cylinder's COM from U1, the thigh's in the thigh frame (3,), the UPS
    cylinder's from U, the rod's from S [m]; the body-fixed parts' first moment in the body frame (3,)
    [kg m]; the total mass [kg]."""
    m = geom.leg_masses
    fixed_m, fixed_c = body_fixed_coms(geom)
    return np.array(
        [
            m.up_cylinder_kg,
            m.thigh_kg,
            m.ups_cylinder_kg,
            m.ups_rod_kg,
            m.up_cylinder_com_from_u_m,
            *m.thigh_com_in_thigh_m,
            m.ups_cylinder_com_from_u_m,
            m.ups_rod_com_from_s_m,
            *(fixed_m @ fixed_c),
            geom.total_mass_kg,
        ]
    )


def cog_world_of_feet(geom: RobotGeometry, p0: Array, R0: Array, feet_w_m: Array) -> Array:
    """Whole-robot COG (3,) [m] with the legs by IK to world feet (6, 3): :func:`cog_of_feet`, raising like
    body_ik."""
    cache = geom.__dict__
    if "_mass_constants" not in cache:
        cache["_mass_constants"] = mass_constants(geom)
    out = np.empty(3)
    status = cog_of_feet(
        np.asarray(p0, dtype=float),
        np.asarray(R0, dtype=float),
        np.asarray(feet_w_m, dtype=float),
        geom.R_leg_body,
        geom.hip_in_leg,
        geom.R_body_leg,
        geom.hip_in_body,
        constants_of(geom.leg),
        cache["_mass_constants"],
        out,
    )
    raise_for_status(status, "foot position")
    return out


def constants_of(geom: LegGeometry) -> Array:
    """:func:`leg_constants` of ``geom``, computed once per geometry object."""
    cache = geom.__dict__
    if "_kernel_constants" not in cache:
        cache["_kernel_constants"] = leg_constants(geom)
    return cache["_kernel_constants"]


def raise_for_status(status: int, what: str) -> None:
    """The numpy functions' exceptions for a kernel status: ValueError for non-finite input,
    WorkspaceError (a ValueError) for a pose no leg can take."""
    if status == NOT_FINITE:
        raise ValueError(f"{what} must be finite")
    if status == OUT_OF_WORKSPACE:
        raise WorkspaceError(f"{what}: no leg pose reaches it (outside the IK's domain, or FK did not converge)")
