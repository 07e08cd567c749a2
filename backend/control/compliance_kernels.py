"""Compiled per-tick math of the compliance and posture blocks (backend/control/compliance.py, posture.py).

The numpy functions are the definitions, and tests/test_kernels.py checks each
kernel against them on random inputs:

- :func:`largest_shares` = compliance.largest_shares_n (statics over support sets);
- :func:`impedance_step` = FootImpedance.update (eq 18 discretised, offsets clamped);
- :func:`share_load_step` = ComplianceController.share_load (stance load sharing, with
  compliance.load_shares_n);
- :func:`desired_forces` = compliance.desired_forces_n;
- :func:`level_rotation` = PostureController.update's trim and posture.leveled_rotation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba import types as nt

from backend.control.stability_kernels import BOOL_IN, BOOL_INOUT
from robot_model.kernels import IN1, IN2, IN3, OUT1, OUT2
from robot_model.rotations import Array

BOOL_IN2 = nt.Array(nt.boolean, 2, "A", readonly=True)


@njit(
    nt.void(IN2, BOOL_IN2, BOOL_IN, nt.boolean, nt.float64, nt.float64, nt.float64, OUT1),
    cache=True,
    error_model="numpy",
)
def largest_shares(
    feet_xy_m: Array,
    support: Array,
    extra: Array,
    use_extra: bool,
    cog_x: float,
    cog_y: float,
    total_n: float,
    out: Array,
) -> None:
    """Each foot's largest static share (n,) [N] of ``total_n`` centred at the COG over the support sets
    (rows of ``support`` (k, n), and ``extra`` (n,) when ``use_extra``; sets of fewer than three feet or
    on a line skipped), at least total / n."""
    n = feet_xy_m.shape[0]
    for i in range(n):
        out[i] = total_n / n
    for s in range(support.shape[0] + (1 if use_extra else 0)):
        members = support[s] if s < support.shape[0] else extra
        count = cx = cy = 0.0
        for i in range(n):
            if members[i]:
                count += 1.0
                cx += feet_xy_m[i, 0]
                cy += feet_xy_m[i, 1]
        size = count
        count = max(count, 1.0)
        cx, cy = cx / count, cy / count
        sxx = syy = sxy = 0.0
        for i in range(n):
            if members[i]:
                dx, dy = feet_xy_m[i, 0] - cx, feet_xy_m[i, 1] - cy
                sxx += dx * dx
                syy += dy * dy
                sxy += dx * dy
        det = sxx * syy - sxy * sxy
        if not (size >= 3 and det > 1e-9 * (sxx + syy) ** 2):
            continue
        mx, my = total_n * (cog_x - cx), total_n * (cog_y - cy)
        lx, ly = (syy * mx - sxy * my) / det, (sxx * my - sxy * mx) / det
        for i in range(n):
            if members[i]:
                share = total_n / count + (feet_xy_m[i, 0] - cx) * lx + (feet_xy_m[i, 1] - cy) * ly
                out[i] = max(out[i], share)


@njit(nt.void(IN3, IN2, IN1, OUT2, OUT2, IN2), cache=True, error_model="numpy")
def impedance_step(a: Array, b: Array, limit_m: Array, offset_m: Array, rate_mps: Array, force_error_n: Array) -> None:
    """Eq (18) one tick for n feet, three axes, in place: s <- Ad s + Bd dF per axis (a (2, 2, 3), b (2, 3)),
    the offset clamped to +-limit (3,) with its rate zeroed there (no wind-up)."""
    for i in range(offset_m.shape[0]):
        for j in range(3):
            x, v, f = offset_m[i, j], rate_mps[i, j], force_error_n[i, j]
            x_new = a[0, 0, j] * x + a[0, 1, j] * v + b[0, j] * f
            v_new = a[1, 0, j] * x + a[1, 1, j] * v + b[1, j] * f
            clamped = min(max(x_new, -limit_m[j]), limit_m[j])
            offset_m[i, j] = clamped
            rate_mps[i, j] = 0.0 if clamped != x_new else v_new


@njit(nt.void(BOOL_IN, IN2, IN1, OUT2), cache=True, error_model="numpy")
def desired_forces(stance: Array, measured_n: Array, limit_z_n: Array, out: Array) -> None:
    """Desired ground force per foot (n, 3): zero in swing, the measured force in stance, its z capped at
    ``limit_z_n`` (n,) (NaN: no cap)."""
    for i in range(measured_n.shape[0]):
        for j in range(3):
            out[i, j] = measured_n[i, j] if stance[i] else 0.0
        if stance[i] and not math.isnan(limit_z_n[i]):
            out[i, 2] = min(out[i, 2], limit_z_n[i])


@njit(
    nt.void(
        BOOL_IN, BOOL_IN, IN1, IN2, OUT1, BOOL_INOUT, OUT1, OUT1,
        nt.float64, nt.float64, nt.float64, nt.float64, nt.float64,
    ),
    cache=True,
    error_model="numpy",
)  # fmt: skip
def share_load_step(
    support: Array,
    touching: Array,
    force_z_n: Array,
    feet_w_m: Array,
    held_s: Array,
    held_contact: Array,
    load_offset_z_m: Array,
    rate_out: Array,
    dt_s: float,
    settle_s: float,
    release_s: float,
    share_rate_m_per_n_s: float,
    max_offset_m: float,
) -> None:
    """One tick of stance load sharing (ComplianceController.share_load), in place on held_s, held_contact
    and load_offset_z_m (n,); the offsets' rates into ``rate_out``."""
    n = support.shape[0]
    standing = np.zeros(n, dtype=np.bool_)
    settled = np.zeros(n, dtype=np.bool_)
    count = 0
    for i in range(n):
        held_s[i] = held_s[i] + dt_s if support[i] and touching[i] == held_contact[i] else dt_s
        held_contact[i] = touching[i]
        settled[i] = support[i] and held_s[i] >= settle_s - 1e-9
        standing[i] = settled[i] and touching[i]
        if standing[i]:
            count += 1
        rate_out[i] = 0.0 if support[i] else -load_offset_z_m[i] / release_s
    if share_rate_m_per_n_s > 0.0 and count >= 3:
        f = np.empty(count)
        xs, ys = np.empty(count), np.empty(count)
        c = 0
        for i in range(n):
            if standing[i]:
                f[c], xs[c], ys[c] = max(force_z_n[i], 0.0), feet_w_m[i, 0], feet_w_m[i, 1]
                c += 1
        mean = 0.0
        for c in range(count):
            mean += f[c]
        mean /= count
        shares = f.copy()  # load_shares_n: three feet carry a determinate load
        if count > 3:
            mx_c, my_c = 0.0, 0.0
            for c in range(count):
                mx_c += xs[c]
                my_c += ys[c]
            mx_c, my_c = mx_c / count, my_c / count
            sxx = syy = sxy = mx = my = 0.0
            for c in range(count):
                dx, dy = xs[c] - mx_c, ys[c] - my_c
                sxx += dx * dx
                syy += dy * dy
                sxy += dx * dy
                mx += dx * f[c]
                my += dy * f[c]
            det = sxx * syy - sxy * sxy
            if det > 1e-9 * (sxx + syy) ** 2:
                lx, ly = (syy * mx - sxy * my) / det, (sxx * my - sxy * mx) / det
                for c in range(count):
                    shares[c] = mean + (xs[c] - mx_c) * lx + (ys[c] - my_c) * ly
        c = 0
        for i in range(n):
            if standing[i]:
                rate_out[i] = share_rate_m_per_n_s * (f[c] - max(shares[c], 0.0))  # overloaded: up (retract)
                c += 1
            elif settled[i]:  # hanging: down
                rate_out[i] = -share_rate_m_per_n_s * mean
    for i in range(n):
        new = min(max(load_offset_z_m[i] + rate_out[i] * dt_s, -max_offset_m), max_offset_m)
        rate_out[i] = (new - load_offset_z_m[i]) / dt_s
        load_offset_z_m[i] = new


@njit(nt.void(IN2, IN2, OUT2, OUT2, IN1, IN1, OUT2, OUT2), cache=True, error_model="numpy")
def compliant_feet(
    feet_w_m: Array,
    feet_vel_w_mps: Array,
    offset_m: Array,
    rate_mps: Array,
    load_z_m: Array,
    load_rate_z_mps: Array,
    feet_out: Array,
    feet_vel_out: Array,
) -> None:
    """Eq (20) with the load sharing: offset += (0, 0, load) and rate likewise, in place (n, 3); the
    compliant feet = planned + offset and their velocities = planned + rate into the outputs (n, 3)."""
    for i in range(feet_w_m.shape[0]):
        offset_m[i, 2] += load_z_m[i]
        rate_mps[i, 2] += load_rate_z_mps[i]
        for j in range(3):
            feet_out[i, j] = feet_w_m[i, j] + offset_m[i, j]
            feet_vel_out[i, j] = feet_vel_w_mps[i, j] + rate_mps[i, j]


@njit(nt.void(IN2, IN1, OUT1, nt.float64, nt.float64, OUT2), cache=True, error_model="numpy")
def level_rotation(
    body_rot_w: Array, measured_rpy_rad: Array, tilt_rad: Array, gain_dt: float, max_tilt_rad: float, out: Array
) -> None:
    """The posture trim one tick, in place on tilt (roll, pitch) [rad]: tilt <- clip(tilt - k dt (measured -
    planned), +-max) with the plan's rpy from its rotation (3, 3); ``out`` = R_plan Ry(pitch) Rx(roll)."""
    planned_pitch = math.asin(min(max(-body_rot_w[2, 0], -1.0), 1.0))
    planned_roll = math.atan2(body_rot_w[2, 1], body_rot_w[2, 2])
    roll = min(max(tilt_rad[0] - gain_dt * (measured_rpy_rad[0] - planned_roll), -max_tilt_rad), max_tilt_rad)
    pitch = min(max(tilt_rad[1] - gain_dt * (measured_rpy_rad[1] - planned_pitch), -max_tilt_rad), max_tilt_rad)
    tilt_rad[0], tilt_rad[1] = roll, pitch
    cp, sp, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    # Ry(pitch) Rx(roll) = [[cp, sp sr, sp cr], [0, cr, -sr], [-sp, cp sr, cp cr]]
    for a in range(3):
        r0, r1, r2 = body_rot_w[a, 0], body_rot_w[a, 1], body_rot_w[a, 2]
        out[a, 0] = r0 * cp - r2 * sp
        out[a, 1] = r0 * sp * sr + r1 * cr + r2 * cp * sr
        out[a, 2] = r0 * sp * cr - r1 * sr + r2 * cp * cr
