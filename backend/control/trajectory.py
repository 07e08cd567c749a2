"""Trajectory generation: quintic segments (paper eq 17) for swing feet and the body.

Eq (17): q(t) = q0 + (qT - q0)(10 s^3 - 15 s^4 + 6 s^5), s = t / T, starts and
ends with zero velocity and acceleration. The body also uses the general
quintic through given position, velocity and acceleration at both ends, so a
rolling re-plan starts exactly from the current state (eq 17 is its special
case with zero end rates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.control.trajectory_kernels import quintic_eval, swing_eval
from robot_model.rotations import Array


def quintic_blend(s: float) -> tuple[float, float, float]:
    """Eq (17) blend b(s) = 10 s^3 - 15 s^4 + 6 s^5 and its derivatives db/ds, d2b/ds2; s clipped to [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    s2 = s * s
    return s2 * s * (10.0 - 15.0 * s + 6.0 * s2), 30.0 * s2 * (1.0 - s) ** 2, 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)


@dataclass(frozen=True)
class Quintic:
    """General quintic on [0, T] per axis, from (p0, v0, a0) to (p1, v1, a1); arrays (..., n_axes).

    Outside [0, T] it holds the end state (constant velocity extrapolation is
    the planner's job, not the segment's).
    """

    coeffs: Array  # (6, n) polynomial coefficients c0..c5
    duration_s: float

    @classmethod
    def through(cls, p0: Array, v0: Array, a0: Array, p1: Array, v1: Array, a1: Array, duration_s: float) -> Quintic:
        if not duration_s > 0.0:
            raise ValueError(f"quintic duration must be positive, got {duration_s}")
        p0, v0, a0, p1, v1, a1 = (np.atleast_1d(np.asarray(x, dtype=float)) for x in (p0, v0, a0, p1, v1, a1))
        T = duration_s
        c0, c1, c2 = p0, v0, 0.5 * a0
        # Solve the end conditions for c3..c5 (standard closed form).
        h = p1 - p0 - v0 * T - 0.5 * a0 * T**2
        dv = v1 - v0 - a0 * T
        da = a1 - a0
        c3 = (10.0 * h - 4.0 * dv * T + 0.5 * da * T**2) / T**3
        c4 = (-15.0 * h + 7.0 * dv * T - da * T**2) / T**4
        c5 = (6.0 * h - 3.0 * dv * T + 0.5 * da * T**2) / T**5
        return cls(np.stack([c0, c1, c2, c3, c4, c5]), float(T))

    @classmethod
    def rest_to_rest(cls, p0: Array, p1: Array, duration_s: float) -> Quintic:
        """Eq (17): zero velocity and acceleration at both ends."""
        zero = np.zeros_like(np.atleast_1d(np.asarray(p0, dtype=float)))
        return cls.through(p0, zero, zero, p1, zero, zero, duration_s)

    def __call__(self, t_s: float) -> tuple[Array, Array, Array]:
        """Position, velocity, acceleration at time t (clamped to [0, T])."""
        t = min(max(t_s, 0.0), self.duration_s)
        t2, t3 = t * t, t * t * t
        powers = np.array(
            [
                [1.0, t, t2, t3, t2 * t2, t3 * t2],
                [0.0, 1.0, 2.0 * t, 3.0 * t2, 4.0 * t3, 5.0 * t2 * t2],
                [0.0, 0.0, 2.0, 6.0 * t, 12.0 * t2, 20.0 * t3],
            ]
        )
        pos, vel, acc = powers @ self.coeffs
        return pos, vel, acc

    def write(self, t_s: float, out: Array) -> None:
        """:meth:`__call__` compiled: position, velocity, acceleration into rows of ``out`` (3, n_axes)."""
        quintic_eval(self.coeffs, self.duration_s, t_s, out)


SWING_LIFT_FRACTION = 0.3  # of the swing spent rising to the apex (and lowering at the end)
SWING_TRAVEL_LAG = 0.08  # of the swing spent lifting before any travel (and landing after it)


@dataclass(frozen=True)
class SwingTrajectory:
    """Lift, travel, lower: a foot from ``start`` to ``end`` (world, (3,)) in ``duration_s``.

    z rises by eq (17) to ``max(z0, z1) + step_height`` (or ``apex_z_m`` when given) over the first
    SWING_LIFT_FRACTION of the swing, holds, and falls to z1 over the last; x and
    y follow eq (17) between SWING_TRAVEL_LAG and 1 - SWING_TRAVEL_LAG, so the
    foot leaves and lands vertically, with zero velocity and acceleration at
    both ends. A quick lift unloads the foot early: the measured duty factor
    stays close to the gait's.

    With ``over_line_m`` the lift is measured from the straight line start -> end instead: z is
    z0 + (z1 - z0) b + over_line_m * lift, b the travel's blend and lift the same rise and fall, so
    the foot follows a slope up (or down) rather than rising to the far end's height over its start,
    which squeezed a front leg on a 12 deg ramp past the short end of its stroke.
    """

    start_w_m: Array
    end_w_m: Array
    step_height_m: float
    duration_s: float
    apex_z_m: float | None = None  # None: max(z0, z1) + step height
    over_line_m: float | None = None  # the lift over the straight line start -> end (apex_z_m must be None)

    def __post_init__(self) -> None:
        if not self.duration_s > 0.0:
            raise ValueError(f"swing duration must be positive, got {self.duration_s}")
        if self.apex_z_m is not None and not self.apex_z_m >= max(float(self.start_w_m[2]), float(self.end_w_m[2])):
            raise ValueError(f"swing apex {self.apex_z_m} m is below its start or end")
        if self.over_line_m is not None and (self.apex_z_m is not None or not self.over_line_m >= 0.0):
            raise ValueError(f"a swing's lift over its line must be >= 0 m and alone, got {self.over_line_m}")
        # plain floats: this is evaluated every tick, and numpy scalars are slow
        x0, y0, z0 = (float(v) for v in self.start_w_m)
        x1, y1, z1 = (float(v) for v in self.end_w_m)
        object.__setattr__(self, "_start", (x0, y0, z0))
        object.__setattr__(self, "_delta_xy", (x1 - x0, y1 - y0))
        object.__setattr__(self, "_z_end", z1)
        apex = max(z0, z1) + self.step_height_m if self.apex_z_m is None else float(self.apex_z_m)
        object.__setattr__(self, "_apex", apex)
        over_line = math.nan if self.over_line_m is None else float(self.over_line_m)
        params = (x0, y0, z0, x1 - x0, y1 - y0, z1, apex, over_line, float(self.duration_s))
        object.__setattr__(self, "_params", np.array([*params, SWING_TRAVEL_LAG, SWING_LIFT_FRACTION]))

    def __call__(self, t_s: float) -> tuple[Array, Array]:
        """Foot position and velocity (world, (3,)) at time t into the swing."""
        T = self.duration_s
        travel_s = (1.0 - 2.0 * SWING_TRAVEL_LAG) * T
        b, db, _ = quintic_blend((t_s - SWING_TRAVEL_LAG * T) / travel_s)
        x0, y0, z_start = self._start
        dx, dy = self._delta_xy
        rate = db / travel_s
        lift = SWING_LIFT_FRACTION * T
        if self.over_line_m is not None:
            bz, dbz, _ = quintic_blend(min(t_s, T - t_s) / lift)
            dbz = dbz if t_s < 0.5 * T else -dbz
            rise = self._z_end - z_start
            z = z_start + rise * b + self.over_line_m * bz
            vz = rise * rate + self.over_line_m * dbz / lift
            return np.array([x0 + dx * b, y0 + dy * b, z]), np.array([dx * rate, dy * rate, vz])
        apex = self._apex
        if t_s < 0.5 * T:
            bz, dbz, _ = quintic_blend(t_s / lift)
            z, vz = z_start + (apex - z_start) * bz, (apex - z_start) * dbz / lift
        else:  # the lowering mirrors a lift
            z_end = self._z_end
            bz, dbz, _ = quintic_blend((T - t_s) / lift)
            z, vz = z_end + (apex - z_end) * bz, -(apex - z_end) * dbz / lift
        return np.array([x0 + dx * b, y0 + dy * b, z]), np.array([dx * rate, dy * rate, vz])

    def write(self, t_s: float, pos_out: Array, vel_out: Array) -> None:
        """:meth:`__call__` compiled, into ``pos_out`` and ``vel_out`` (3,)."""
        swing_eval(self._params, t_s, pos_out, vel_out)


@dataclass(frozen=True)
class LandingTrajectory:
    """A foot brought down from mid-swing: a quintic per axis from its current position and
    velocity to ``end`` with zero velocity and acceleration (an interrupted swing)."""

    start_w_m: Array
    start_vel_w_mps: Array
    end_w_m: Array
    duration_s: float

    def __post_init__(self) -> None:
        zero = np.zeros(3)
        segment = Quintic.through(self.start_w_m, self.start_vel_w_mps, zero, self.end_w_m, zero, zero, self.duration_s)
        object.__setattr__(self, "_segment", segment)

    def __call__(self, t_s: float) -> tuple[Array, Array]:
        pos, vel, _ = self._segment(t_s)
        return pos, vel

    def write(self, t_s: float, pos_out: Array, vel_out: Array) -> None:
        """:meth:`__call__` into ``pos_out`` and ``vel_out`` (3,)."""
        state = np.empty((3, 3))
        self._segment.write(t_s, state)
        pos_out[:], vel_out[:] = state[0], state[1]


@dataclass(frozen=True)
class HoldTrajectory:
    """A foot that has touched down: it stays at ``end_w_m`` (world, (3,)) with zero velocity."""

    end_w_m: Array

    def __call__(self, t_s: float) -> tuple[Array, Array]:
        return self.end_w_m.copy(), np.zeros(3)

    def write(self, t_s: float, pos_out: Array, vel_out: Array) -> None:
        """:meth:`__call__` into ``pos_out`` and ``vel_out`` (3,)."""
        pos_out[:], vel_out[:] = self.end_w_m, 0.0


Trajectory = SwingTrajectory | LandingTrajectory | HoldTrajectory  # what a foot in a step follows
