"""Compiled evaluation of the trajectories of backend/control/trajectory.py, for the servo tick.

The classes' ``__call__`` are the definitions (eq 17 and the swing's lift,
travel and lower); these kernels compute the same values into given arrays,
and tests/test_kernels.py checks them against the definitions.
"""

from __future__ import annotations

import math

from numba import njit
from numba import types as nt

from robot_model.kernels import IN1, IN2, OUT1, OUT2
from robot_model.rotations import Array

# swing parameter layout (SwingTrajectory._params): start xyz, travel dx dy, end z, apex z, lift over the
# line (NaN: none), duration, travel lag and lift fraction
SWING_PARAMS = 11


@njit(nt.void(IN2, nt.float64, nt.float64, OUT2), cache=True, error_model="numpy")
def quintic_eval(coeffs: Array, duration_s: float, t_s: float, out: Array) -> None:
    """Quintic c0..c5 (6, n) at t clamped to [0, T]: position, velocity, acceleration into out (3, n)."""
    t = min(max(t_s, 0.0), duration_s)
    for a in range(coeffs.shape[1]):
        c0, c1, c2, c3, c4, c5 = coeffs[0, a], coeffs[1, a], coeffs[2, a], coeffs[3, a], coeffs[4, a], coeffs[5, a]
        out[0, a] = c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * c5))))
        out[1, a] = c1 + t * (2.0 * c2 + t * (3.0 * c3 + t * (4.0 * c4 + t * 5.0 * c5)))
        out[2, a] = 2.0 * c2 + t * (6.0 * c3 + t * (12.0 * c4 + t * 20.0 * c5))


@njit(nt.UniTuple(nt.float64, 2)(nt.float64), cache=True, error_model="numpy")
def _blend(s: float) -> tuple[float, float]:
    """Eq (17) blend and its derivative (trajectory.quintic_blend), s clipped to [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    s2 = s * s
    return s2 * s * (10.0 - 15.0 * s + 6.0 * s2), 30.0 * s2 * (1.0 - s) ** 2


@njit(nt.void(IN1, nt.float64, OUT1, OUT1), cache=True, error_model="numpy")
def swing_eval(params: Array, t_s: float, pos_out: Array, vel_out: Array) -> None:
    """SwingTrajectory.__call__: foot position and velocity (3,) at t into the swing."""
    x0, y0, z_start, dx, dy, z_end, apex, over_line = (
        params[0],
        params[1],
        params[2],
        params[3],
        params[4],
        params[5],
        params[6],
        params[7],
    )
    T, lag, lift_fraction = params[8], params[9], params[10]
    travel_s = (1.0 - 2.0 * lag) * T
    b, db = _blend((t_s - lag * T) / travel_s)
    rate = db / travel_s
    lift = lift_fraction * T
    if not math.isnan(over_line):
        bz, dbz = _blend(min(t_s, T - t_s) / lift)
        dbz = dbz if t_s < 0.5 * T else -dbz
        rise = z_end - z_start
        z = z_start + rise * b + over_line * bz
        vz = rise * rate + over_line * dbz / lift
    elif t_s < 0.5 * T:
        bz, dbz = _blend(t_s / lift)
        z, vz = z_start + (apex - z_start) * bz, (apex - z_start) * dbz / lift
    else:  # the lowering mirrors a lift
        bz, dbz = _blend((T - t_s) / lift)
        z, vz = z_end + (apex - z_end) * bz, -(apex - z_end) * dbz / lift
    pos_out[0], pos_out[1], pos_out[2] = x0 + dx * b, y0 + dy * b, z
    vel_out[0], vel_out[1], vel_out[2] = dx * rate, dy * rate, vz
