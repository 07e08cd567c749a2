"""Kinematics of one UP-2UPS parallel leg, vectorised over any leading shape.

Leg frame: origin at U1. The thigh orientation is R_t = Ry(alpha) Rz(beta)
(U1 turns about leg y by alpha, then about the rotated z by beta) and the thigh
origin lies l1 along the rotated x. A thigh-fixed point p sits at
P = R_t (l1 e_x + p). The joint coordinates theta = (alpha, beta, l1) describe
the leg completely, which gives the analytic Jacobians

    A = d foot / d theta = R_t A_loc,   A_loc = [[0, -sy, 1], [0, L, 0], [c, 0, 0]],
    B = d (l1, l2, l3) / d theta,       rows e_z and u_k^T dS_k/dtheta (k = 2, 3),
    J = d foot / d lengths = A B^-1,    J^-1 = B A^-1 = B A_loc^-1 R_t^T,

with (sx, sy) the foot in the thigh frame, L = l1 + sx, c = sin(beta) sy -
cos(beta) L and u_k the unit vector from U_k to S_k. Everything is written with
cos/sin of alpha and beta taken straight from the foot position (no trig and no
3x3 inversions in the loop): the six legs' IK and both Jacobians are one pass of
elementwise numpy.

Actuator coordinates are extensions q = l - l_home in [0, stroke] [m].
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from robot_model.geometry import LegGeometry
from robot_model.rotations import Array

LIMIT_NAMES = (
    "actuator 1 stroke",
    "actuator 2 stroke",
    "actuator 3 stroke",
    "U1 cone",
    "U2 cone",
    "U3 cone",
    "S2 cone",
    "S3 cone",
)


class WorkspaceError(ValueError):
    """A foot target or actuator state outside the leg's workspace; the message names the limit."""


def _last(stacked: Array) -> Array:
    """Move the leading (component) axis of a stacked array last: (3, ...) -> (..., 3)."""
    return stacked.transpose(*range(1, stacked.ndim), 0)


def _rotate(ca: Array, sa: Array, cb: Array, sb: Array, vx: Array, vy: Array, vz: Array) -> tuple[Array, Array, Array]:
    """Components of R_t v = Ry(alpha) Rz(beta) v."""
    w0 = cb * vx - sb * vy
    return ca * w0 + sa * vz, sb * vx + cb * vy, ca * vz - sa * w0


@dataclass(frozen=True, eq=False)
class LegPose:
    """State of a leg (or a batch of legs, leading shape (...)) from inverse kinematics.

    Stored component-major so the hot path never stacks: ``limb_*`` arrays have
    shape (2, ...) for the UPS limbs 2 and 3. Stacked views (``s_points_m``,
    ``limb_dirs``, ...) are computed on first use.
    """

    geom: LegGeometry
    foot_m: Array  # (..., 3) foot-sphere centre in the leg frame [m]
    q_m: Array  # (..., 3) actuator extensions [m]
    cos_alpha: Array
    sin_alpha: Array
    cos_beta: Array
    sin_beta: Array
    limb_s: tuple[Array, Array, Array]  # S2/S3 components, each (2, ...) [m]
    limb_u: tuple[Array, Array, Array]  # unit U->S components, each (2, ...)
    limb_len_m: Array  # (2, ...) [m]
    b_rows: tuple[Array, Array, Array]  # d l_k / d theta for k = 2, 3: each (2, ...)

    @property
    def l1_m(self) -> Array:
        return self.q_m[..., 0] + self.geom.up_home_length_m

    @cached_property
    def alpha_rad(self) -> Array:
        return np.arctan2(self.sin_alpha, self.cos_alpha)

    @cached_property
    def beta_rad(self) -> Array:
        return np.arctan2(self.sin_beta, self.cos_beta)

    @cached_property
    def R_thigh(self) -> Array:
        """R_t = Ry(alpha) Rz(beta), (..., 3, 3)."""
        ca, sa, cb, sb = self.cos_alpha, self.sin_alpha, self.cos_beta, self.sin_beta
        zero = np.zeros_like(ca)
        return np.stack(
            [
                np.stack([ca * cb, -ca * sb, sa], -1),
                np.stack([sb, cb, zero], -1),
                np.stack([-sa * cb, sa * sb, ca], -1),
            ],
            -2,
        )

    @cached_property
    def s_points_m(self) -> Array:
        """S2, S3 in the leg frame (..., 2, 3) [m]."""
        return np.moveaxis(np.stack(self.limb_s, -1), 0, -2)

    @cached_property
    def limb_dirs(self) -> Array:
        """Unit vectors U -> S of the UPS limbs (..., 2, 3)."""
        return np.moveaxis(np.stack(self.limb_u, -1), 0, -2)

    @cached_property
    def limb_lengths_m(self) -> Array:
        """(..., 2) [m]."""
        return np.moveaxis(self.limb_len_m, 0, -1)

    def take(self, index: int | tuple[int, ...]) -> LegPose:
        """The pose of one leg of a batch (leading index)."""
        idx = index if isinstance(index, tuple) else (index,)
        lead = (slice(None), *idx)
        return LegPose(
            geom=self.geom,
            foot_m=self.foot_m[idx],
            q_m=self.q_m[idx],
            cos_alpha=self.cos_alpha[idx],
            sin_alpha=self.sin_alpha[idx],
            cos_beta=self.cos_beta[idx],
            sin_beta=self.sin_beta[idx],
            limb_s=tuple(c[lead] for c in self.limb_s),
            limb_u=tuple(c[lead] for c in self.limb_u),
            limb_len_m=self.limb_len_m[lead],
            b_rows=tuple(c[lead] for c in self.b_rows),
        )


def leg_ik(foot_m: Array, geom: LegGeometry) -> LegPose:
    """Closed-form inverse kinematics: foot-sphere centre in the leg frame (..., 3) -> LegPose.

    |foot|^2 = (l1 + sx)^2 + sy^2 gives l1; alpha = atan2(-fz, fx);
    beta = atan2(fy, hypot(fx, fz)) - atan2(sy, l1 + sx). No limits are
    checked here (see :func:`workspace_violations`); targets closer to U1 than
    the foot offset, or on the U1 axis, raise WorkspaceError.
    """
    foot = np.asarray(foot_m, dtype=float)
    if foot.shape[-1:] != (3,):
        raise ValueError(f"foot position needs shape (..., 3), got {foot.shape}")
    sx, sy, _ = geom.foot_in_thigh
    fx, fy, fz = foot[..., 0], foot[..., 1], foot[..., 2]
    xz = np.hypot(fx, fz)
    r_sq = xz * xz + fy * fy
    radial_sq = r_sq - sy * sy
    if not (min(radial_sq.min(), xz.min()) > 0.0 and radial_sq.max() < np.inf):  # NaN fails this too
        if not np.all(np.isfinite(radial_sq)):
            raise ValueError("foot position must be finite")
        raise WorkspaceError("foot target lies on the U1 axis or inside the foot offset: no leg pose reaches it")
    reach = np.sqrt(radial_sq)
    l1 = reach - sx
    ca, sa = fx / xz, -fz / xz
    cb, sb = (xz * reach + fy * sy) / r_sq, (fy * reach - xz * sy) / r_sq
    # limb constants (2, 1, ..., 1) broadcast against (2, ...) limb arrays
    (ky, kz), (ux0, uy0, uz0) = geom.limb_constants(foot.ndim - 1)
    w0, w1 = cb * l1 - sb * ky, sb * l1 + cb * ky
    s_x, s_y, s_z = ca * w0 + sa * kz, w1, ca * kz - sa * w0
    d_x, d_y, d_z = s_x - ux0, s_y - uy0, s_z - uz0
    length = np.sqrt(d_x * d_x + d_y * d_y + d_z * d_z)
    u_x, u_y, u_z = d_x / length, d_y / length, d_z / length
    b_alpha = u_x * s_z - u_z * s_x  # u . (e_y x S)
    b_beta = (u_z * sa - u_x * ca) * w1 + u_y * w0  # u . R_t (e_z x (l1, ky, kz))
    b_l1 = (u_x * ca + u_z * (-sa)) * cb + u_y * sb  # u . R_t e_x
    q = _last(
        np.array([l1 - geom.up_home_length_m, length[0] - geom.ups_home_length_m, length[1] - geom.ups_home_length_m])
    )
    return LegPose(
        geom=geom,
        foot_m=foot,
        q_m=q,
        cos_alpha=ca,
        sin_alpha=sa,
        cos_beta=cb,
        sin_beta=sb,
        limb_s=(s_x, s_y, s_z),
        limb_u=(u_x, u_y, u_z),
        limb_len_m=length,
        b_rows=(b_alpha, b_beta, b_l1),
    )


def theta_jacobians(pose: LegPose) -> tuple[Array, Array]:
    """A = d foot / d theta (..., 3, 3) and B = d lengths / d theta (..., 3, 3), as matrices."""
    sx, sy, _ = pose.geom.foot_in_thigh
    big_l = pose.l1_m + sx
    c = pose.sin_beta * sy - pose.cos_beta * big_l
    zero, one = np.zeros_like(c), np.ones_like(c)
    a_loc = np.stack(
        [np.stack([zero, -sy * one, one], -1), np.stack([zero, big_l, zero], -1), np.stack([c, zero, zero], -1)], -2
    )
    a = pose.R_thigh @ a_loc
    row0 = np.stack([zero, zero, one], -1)[..., None, :]
    rows = np.moveaxis(np.stack(pose.b_rows, -1), 0, -2)
    return a, np.concatenate([row0, rows], -2)


def _b_inverse(pose: LegPose) -> tuple[Array, Array, Array]:
    """Rows of B^-1 (theta' per length rate), each component-major (3, ...).

    B = [[0, 0, 1], [p, q, r], [s, t, w]]; theta_3 = l1' and the 2x2 block
    [[p, q], [s, t]] gives theta_1, theta_2.
    """
    (p, s), (q, t), (r, w) = pose.b_rows
    inv_det = 1.0 / (p * t - q * s)
    zero, one = np.zeros_like(inv_det), np.ones_like(inv_det)
    theta1 = np.array([q * w - t * r, t, -q]) * inv_det
    theta2 = np.array([s * r - p * w, -s, p]) * inv_det
    theta3 = np.array([one, zero, zero])
    return theta1, theta2, theta3


def leg_jacobian(pose: LegPose) -> Array:
    """J = d foot / d q: foot velocity in the leg frame per actuator velocity, (..., 3, 3).

    J = R_t A_loc B^-1, column j being R_t (-sy th2_j + th3_j, L th2_j, c th1_j).
    """
    sx, sy, _ = pose.geom.foot_in_thigh
    big_l = pose.l1_m + sx
    c = pose.sin_beta * sy - pose.cos_beta * big_l
    th1, th2, th3 = _b_inverse(pose)
    cols = _rotate(pose.cos_alpha, pose.sin_alpha, pose.cos_beta, pose.sin_beta, th3 - sy * th2, big_l * th2, c * th1)
    stacked = np.array(cols)  # (i, j, ...)
    return stacked.transpose(*range(2, stacked.ndim), 0, 1)


def leg_jacobian_inverse(pose: LegPose) -> Array:
    """J^-1 = d q / d foot: actuator velocity per foot velocity in the leg frame, (..., 3, 3).

    Row k is R_t g_k with g_k = (b_k3, (b_k2 + sy b_k3) / L, b_k1 / c) the k-th
    row of B A_loc^-1 (row 0 of B being e_z).
    """
    sx, sy, _ = pose.geom.foot_in_thigh
    big_l = pose.l1_m + sx
    c = pose.sin_beta * sy - pose.cos_beta * big_l
    b_alpha, b_beta, b_l1 = pose.b_rows
    one = np.ones_like(c)
    g_x = np.array([one, b_l1[0], b_l1[1]])
    g_y = np.array([sy / big_l, (b_beta[0] + sy * b_l1[0]) / big_l, (b_beta[1] + sy * b_l1[1]) / big_l])
    g_z = np.array([np.zeros_like(c), b_alpha[0] / c, b_alpha[1] / c])
    rows = _rotate(pose.cos_alpha, pose.sin_alpha, pose.cos_beta, pose.sin_beta, g_x, g_y, g_z)
    stacked = np.array(rows)  # (i, k, ...)
    return stacked.transpose(*range(2, stacked.ndim), 1, 0)


def leg_fk(
    q_m: Array,
    geom: LegGeometry,
    initial_foot_m: Array | None = None,
    *,
    tol_m: float = 1e-12,
    max_iter: int = 30,
) -> Array:
    """Forward kinematics by Newton's method on the closed-form IK: q (..., 3) -> foot (..., 3).

    Iterates foot <- foot - J(foot) (q(foot) - q). Raises WorkspaceError when it
    does not converge (lengths no leg pose can take).
    """
    q = np.asarray(q_m, dtype=float)
    if q.shape[-1:] != (3,) or not np.all(np.isfinite(q)):
        raise ValueError(f"actuator extensions need a finite shape (..., 3), got {q.shape}")
    if initial_foot_m is None:
        foot = np.zeros(q.shape)
        foot[..., 0] = geom.up_home_length_m + q[..., 0] + geom.foot_in_thigh[0]
    else:
        foot = np.broadcast_to(np.asarray(initial_foot_m, dtype=float), q.shape).copy()
    residual = np.full(q.shape, np.inf)
    with np.errstate(all="ignore"):  # a diverging iterate is reported below, not warned about
        for _ in range(max_iter):
            try:
                pose = leg_ik(foot, geom)
            except ValueError:  # the iterate left the IK's domain
                break
            residual = pose.q_m - q
            if np.max(np.abs(residual)) < tol_m:
                return foot
            foot = foot - (leg_jacobian(pose) @ residual[..., None])[..., 0]
    raise WorkspaceError(
        f"forward kinematics did not converge (residual {np.max(np.abs(residual)):.3g} m): "
        "no leg pose has these actuator lengths"
    )


def cone_angles_rad(pose: LegPose) -> Array:
    """Cone angles (..., 5): U1, U2, U3 from leg x; S2, S3 from the thigh x axis.

    A U joint's cone angle is acos(cos(alpha) cos(beta)), the angle of its axis
    from leg x.
    """
    ca, sa, cb, sb = pose.cos_alpha, pose.sin_alpha, pose.cos_beta, pose.sin_beta
    u_x, u_y, u_z = pose.limb_u
    u1 = np.arccos(np.clip(ca * cb, -1.0, 1.0))
    u23 = np.arccos(np.clip(u_x, -1.0, 1.0))
    s23 = np.arccos(np.clip(u_x * ca * cb + u_y * sb - u_z * sa * cb, -1.0, 1.0))
    return np.concatenate([u1[None], u23, s23]).transpose(*range(1, ca.ndim + 1), 0)


def limit_margins(pose: LegPose) -> Array:
    """Signed distance to each limit of LIMIT_NAMES, (..., 8): negative means violated.

    Strokes in metres (to the nearer end), cones in radians.
    """
    geom = pose.geom
    stroke_margin = np.minimum(pose.q_m, geom.stroke_m - pose.q_m)
    return np.concatenate([stroke_margin, geom.cone_limit_rad - cone_angles_rad(pose)], axis=-1)


def workspace_violations(pose: LegPose) -> list[str]:
    """Human-readable description of every violated limit of a single leg pose (empty if reachable)."""
    margins = limit_margins(pose)
    if margins.ndim != 1:
        raise ValueError("workspace_violations describes one leg pose; use limit_margins for batches")
    geom = pose.geom
    cones_deg = np.rad2deg(cone_angles_rad(pose))
    messages = []
    for k, name in enumerate(LIMIT_NAMES):
        if margins[k] >= 0.0:
            continue
        if k < 3:
            messages.append(f"{name}: extension {pose.q_m[k]:.4f} m outside [0, {geom.stroke_m:.3f}] m")
        else:
            limit_deg = np.rad2deg(geom.cone_limit_rad)
            messages.append(f"{name}: {cones_deg[k - 3]:.1f} deg exceeds {limit_deg:.1f} deg")
    return messages


def reachable_leg_ik(foot_m: Array, geom: LegGeometry, *, leg_label: str = "leg") -> LegPose:
    """IK for one foot target that raises WorkspaceError naming each violated limit."""
    try:
        pose = leg_ik(foot_m, geom)
    except WorkspaceError as err:
        raise WorkspaceError(f"{leg_label}: {err}") from None
    messages = workspace_violations(pose)
    if messages:
        raise WorkspaceError(f"{leg_label}: foot target unreachable: " + "; ".join(messages))
    return pose
