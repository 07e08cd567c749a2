"""Compiled per-tick math of the stability observer (backend/control/stability.py), on scalars.

- :func:`filter_forces`: the steady-state Kalman filter of the six vertical foot
  forces (quiet and agile gains, the quiet model's horizon prediction, eq 26) and
  the contact hysteresis (:func:`backend.control.stability.filter_step`), in place
  on the observer's state.
- :func:`support_margin`: the support polygon of the feet in contact
  (:func:`backend.control.stability.convex_hull`), the ZMP from the filtered and the
  predicted forces (eq 24, :func:`zmp_from_forces`) and both margins (eq 25,
  :func:`margin`).

The numpy functions named are the definitions; tests/test_kernels.py checks the
kernels against them on random inputs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba import types as nt

from robot_model.kernels import IN1, IN2, OUT1, OUT2
from robot_model.rotations import Array

BOOL_INOUT = nt.boolean[::1]
BOOL_IN = nt.Array(nt.boolean, 1, "A", readonly=True)
ZMP_PRESENT, ZMP_PREDICTED_PRESENT = 1, 2  # bits of support_margin's flags


@njit(
    nt.int64(
        OUT2,
        OUT2,
        BOOL_INOUT,
        IN1,
        IN1,
        IN1,
        nt.float64,
        nt.float64,
        nt.float64,
        nt.float64,
        nt.int64,
        OUT1,
        OUT1,
        OUT1,
        OUT1,
    ),
    cache=True,
    error_model="numpy",
)
def filter_forces(
    x: Array,
    quiet: Array,
    contact: Array,
    z: Array,
    gain: Array,
    maneuver_gain: Array,
    dt_s: float,
    maneuver_threshold_n: float,
    contact_on_n: float,
    contact_off_n: float,
    horizon_ticks: int,
    force: Array,
    rate: Array,
    next_force: Array,
    predicted: Array,
) -> int:
    """One tick of the force filter for n feet.

    State (updated in place): x (2, n) filtered force and rate, quiet (2, n) the same through the quiet
    model alone, contact (n,). In: measured forces z (n,), gains (2,). Out: filtered force, rate, the
    force one tick ahead and ``horizon_ticks`` ahead on the quiet model's rate, both clipped at 0.
    Returns the contact set as a bit mask (bit i: foot i).
    """
    mask = 0
    for i in range(z.shape[0]):
        f_prior = x[0, i] + dt_s * x[1, i]
        innovation = z[i] - f_prior
        if abs(innovation) > maneuver_threshold_n:
            k_force, k_rate = maneuver_gain[0], maneuver_gain[1]
        else:
            k_force, k_rate = gain[0], gain[1]
        f = f_prior + k_force * innovation
        r = x[1, i] + k_rate * innovation
        x[0, i], x[1, i] = f, r
        quiet_force = quiet[0, i] + dt_s * quiet[1, i]
        quiet_innovation = z[i] - quiet_force
        quiet[0, i] = quiet_force + gain[0] * quiet_innovation
        quiet[1, i] = quiet[1, i] + gain[1] * quiet_innovation
        contact[i] = f > contact_off_n if contact[i] else f > contact_on_n
        force[i], rate[i] = f, r
        next_force[i] = max(f + dt_s * r, 0.0)
        predicted[i] = max(f + horizon_ticks * dt_s * quiet[1, i], 0.0)
        if contact[i]:
            mask |= 1 << i
    return mask


@njit(cache=True, error_model="numpy")
def _push(points: Array, chain: Array, base: int, m: int, p: int) -> int:
    """Monotone chain step: drop the chain's last points (from ``base`` on) that ``p`` turns clockwise or
    straight from, append ``p``; the new chain end."""
    while m - base >= 2:
        o, a = chain[m - 2], chain[m - 1]
        turn = (points[a, 0] - points[o, 0]) * (points[p, 1] - points[o, 1]) - (points[a, 1] - points[o, 1]) * (
            points[p, 0] - points[o, 0]
        )
        if not turn <= 0.0:
            break
        m -= 1
    chain[m] = p
    return m + 1


@njit(nt.int64(IN2, OUT2), cache=True, error_model="numpy")
def hull_of(points: Array, hull_out: Array) -> int:
    """Counter-clockwise convex hull of n 2-D points (n, 2) (the monotone chain of ``convex_hull``) into
    ``hull_out`` (>= n, 2). Returns the vertex count."""
    n = points.shape[0]
    order = np.empty(n, dtype=np.int64)
    for i in range(n):  # insertion sort by (x, y)
        j = i
        while j > 0 and (
            points[order[j - 1], 0] > points[i, 0]
            or (points[order[j - 1], 0] == points[i, 0] and points[order[j - 1], 1] > points[i, 1])
        ):
            order[j] = order[j - 1]
            j -= 1
        order[j] = i
    if n < 3:
        for i in range(n):
            hull_out[i, 0], hull_out[i, 1] = points[order[i], 0], points[order[i], 1]
        return n
    chain = np.empty(2 * n, dtype=np.int64)
    m = 0
    for i in range(n):  # lower chain
        m = _push(points, chain, 0, m, order[i])
    lower = m - 1  # the lower chain's last point starts the upper chain
    base = m
    for i in range(n - 1, -1, -1):  # upper chain
        m = _push(points, chain, base, m, order[i])
    count = 0
    for c in range(lower):
        hull_out[count, 0], hull_out[count, 1] = points[chain[c], 0], points[chain[c], 1]
        count += 1
    for c in range(base, m - 1):
        hull_out[count, 0], hull_out[count, 1] = points[chain[c], 0], points[chain[c], 1]
        count += 1
    return count


@njit(nt.float64(nt.float64, nt.float64, IN2, nt.int64, nt.float64), cache=True, error_model="numpy")
def margin_of(px: float, py: float, hull: Array, n_hull: int, reference_m: float) -> float:
    """Eq (25) of a point over the first ``n_hull`` vertices of a counter-clockwise hull: min edge distance
    over H clipped to [0, 1]; 0 for fewer than three vertices or no reference."""
    if n_hull < 3 or reference_m <= 0.0:
        return 0.0
    smallest = math.inf
    for j in range(n_hull):
        ax, ay = hull[j, 0], hull[j, 1]
        b = j + 1 if j + 1 < n_hull else 0
        ex, ey = hull[b, 0] - ax, hull[b, 1] - ay
        distance = (ex * (py - ay) - ey * (px - ax)) / math.hypot(ex, ey)
        smallest = min(smallest, distance)
    return min(max(smallest / reference_m, 0.0), 1.0)


@njit(
    nt.Tuple((nt.int64, nt.int64, nt.float64, nt.float64))(IN2, BOOL_IN, IN1, IN1, nt.float64, OUT2, OUT2),
    cache=True,
    error_model="numpy",
)
def support_margin(
    feet_w_m: Array,
    contact: Array,
    force_n: Array,
    predicted_n: Array,
    reference_m: float,
    hull_out: Array,
    zmp_out: Array,
) -> tuple[int, int, float, float]:
    """Support polygon, ZMPs and margins of one tick.

    In: feet (n, >=2) world [m], contact (n,), filtered and predicted vertical forces (n,) [N], H [m].
    Out: the hull of the feet in contact into ``hull_out`` (>= n, 2), the ZMP of the filtered forces
    into ``zmp_out[0]`` and of the predicted ones into ``zmp_out[1]`` (feet in contact, forces clipped at 0).
    Returns (hull vertex count, flags ZMP_PRESENT | ZMP_PREDICTED_PRESENT, margin, predicted margin).
    """
    n = feet_w_m.shape[0]
    count = 0
    for i in range(n):
        if contact[i]:
            count += 1
    points = np.empty((count, 2))
    c = 0
    for i in range(n):
        if contact[i]:
            points[c, 0], points[c, 1] = feet_w_m[i, 0], feet_w_m[i, 1]
            c += 1
    n_hull = hull_of(points, hull_out)
    flags = 0
    etas = np.zeros(2)
    for row in range(2):
        forces = force_n if row == 0 else predicted_n
        total = sx = sy = 0.0
        for i in range(n):
            f = max(forces[i], 0.0) if contact[i] else 0.0
            total += f
            sx += feet_w_m[i, 0] * f
            sy += feet_w_m[i, 1] * f
        if total > 1e-6:
            zmp_out[row, 0], zmp_out[row, 1] = sx / total, sy / total
            flags |= ZMP_PRESENT if row == 0 else ZMP_PREDICTED_PRESENT
            etas[row] = margin_of(zmp_out[row, 0], zmp_out[row, 1], hull_out, n_hull, reference_m)
    return n_hull, flags, etas[0], etas[1]


def compiled_hull(points: Array) -> Array:
    """:func:`backend.control.stability.convex_hull` compiled: the counter-clockwise hull (m, 2) of (n, 2)."""
    pts = np.asarray(points, dtype=float)
    out = np.empty((max(len(pts), 1), 2))
    return out[: hull_of(pts, out)]


def compiled_margin(point: Array | None, hull: Array, reference_m: float) -> float:
    """:func:`backend.control.stability.margin` compiled (eq 25)."""
    if point is None:
        return 0.0
    return margin_of(float(point[0]), float(point[1]), hull, len(hull), reference_m)
