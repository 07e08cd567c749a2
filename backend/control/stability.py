"""Stability observer: Kalman-filtered foot forces, ZMP and the (predicted) stability margin.

Paper eqs (23)-(26).

- Foot forces: each foot's vertical force F and its rate F' follow a
  constant-rate model, x(k+1) = A x(k) + w, A = [[1, dt], [0, 1]], observed
  through z = F + v. The six feet share one model, so they share one
  covariance and one gain; the steady-state gains are computed once with
  filterpy (Riccati iteration of ``filterpy.kalman.predict/update`` until it
  converges), and each tick applies them to all six feet at once. Two process
  noise levels: a quiet model for a foot that stands or swings, an agile one
  for a touch-down or lift-off, chosen per foot and tick by the innovation
  (beyond ``maneuver_sigma`` of the quiet model's expected spread: a
  manoeuvre detector). The predict step (eq 26), X(k|k-1) = A X(k-1|k-1),
  applied n times gives the forces a horizon ahead.
- Contact: filtered force above ``contact_on_n`` turns a foot's contact on,
  below ``contact_off_n`` off (hysteresis).
- ZMP (eq 24): x_zmp = sum x_i F_i / sum F_i over the feet (the centre of
  pressure); the simulator also gives the multibody ZMP (eq 23) as a check.
- Margin (eq 25): eta = min_j h_j / H, h_j the distance from the ZMP to edge
  j of the support polygon (the convex hull of the feet in contact), negative
  outside. H is defined per support pattern: the smallest edge distance of the
  nominal COG projection inside the polygon of the *nominal* footholds of the
  same legs. So the ideal stance of every pattern (six legs, a tripod, four
  legs...) scores 1, eta = 0 means the ZMP is on an edge (tipping), and eta is
  clipped to [0, 1]. Fewer than three feet in contact give eta = 0. Some
  patterns do not surround the nominal COG (the carrying gaits' supports: legs
  3..6 with 1 and 2 held have the middle feet's line as front edge, a triangle
  such as 4, 5, 6 lies behind and beside it; the stairs gait's 1, 2, 3, 6 with
  the rear pair up); there the COG must be moved, and
  H is the polygon's inradius (the largest edge distance any point inside can
  have) whenever the nominal COG is not at least REFERENCE_FLOOR of that
  inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update
from scipy.optimize import linprog

from backend.control.stability_kernels import (
    ZMP_PREDICTED_PRESENT,
    ZMP_PRESENT,
    filter_forces,
    support_margin,
)
from backend.params import tunable, validate
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.kinematics import body_ik
from robot_model.mass import cog_world
from robot_model.rotations import Array


@dataclass(frozen=True, kw_only=True)
class ObserverConfig:
    """Filter and contact tunables of the stability observer."""

    force_noise_n: float = tunable(8.0, 0.1, 50.0, 0.1, "N")  # std of the force sensor noise
    # white-noise force acceleration [N^2/s^3]: sets how fast the filter follows a touch-down
    force_accel_psd: float = tunable(1e9, 1e6, 1e13, 1e6, "N^2/s^3")
    # A touch-down or lift-off is a manoeuvre the quiet model cannot follow: an innovation beyond
    # ``maneuver_sigma`` of its expected spread switches that foot to the agile model for the tick.
    maneuver_accel_psd: float = tunable(1e12, 1e8, 1e14, 1e8, "N^2/s^3")
    maneuver_sigma: float = tunable(3.0, 1.5, 10.0, 0.5)
    horizon_s: float = tunable(0.02, 0.002, 0.5, 0.002, "s")
    contact_on_n: float = tunable(40.0, 5.0, 200.0, 5.0, "N")
    contact_off_n: float = tunable(15.0, 1.0, 150.0, 5.0, "N")

    def __post_init__(self) -> None:
        validate(self)
        if self.contact_off_n >= self.contact_on_n:
            raise ValueError("contact_off_n must be below contact_on_n (hysteresis)")


def steady_state_gain(dt_s: float, noise_n: float, accel_psd: float, max_iter: int = 20000) -> tuple[Array, Array]:
    """Steady-state Kalman gain K (2, 1) and predicted covariance (2, 2) of the constant-rate force model."""
    F = np.array([[1.0, dt_s], [0.0, 1.0]])
    H = np.array([[1.0, 0.0]])
    R = np.array([[noise_n**2]])
    Q = Q_discrete_white_noise(dim=2, dt=dt_s, var=accel_psd)
    x, P = np.zeros((2, 1)), np.diag([1e6, 1e8])
    gain = np.zeros((2, 1))
    for _ in range(max_iter):
        x, P_prior = kf_predict(x, P, F, Q)
        x, P, _, new_gain, _, _ = kf_update(x, P_prior, np.array([[0.0]]), R, H, return_all=True)
        if np.allclose(new_gain, gain, rtol=1e-12, atol=0.0):
            return new_gain, P_prior
        gain = new_gain
    raise RuntimeError("Kalman gain did not converge")


def filter_step(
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
) -> tuple[Array, Array, Array, Array, Array]:
    """One tick of the force filter (module docstring), the definition the observer's compiled kernel
    (stability_kernels.filter_forces) follows: state x, quiet (2, n) and contact (n,), measured forces
    z (n,) -> new (x, quiet, contact) and the forces one tick and ``horizon_ticks`` ahead (n,), >= 0.

    Prior F- = F + dt F', innovation e = z - F-; gain K (the agile one where |e| > threshold);
    F = F- + K_0 e, F' = F' + K_1 e; the quiet model runs beside it with K alone."""
    force, rate = x[0] + dt_s * x[1], x[1]
    innovation = z - force
    agile = np.abs(innovation) > maneuver_threshold_n
    force = force + np.where(agile, maneuver_gain[0], gain[0]) * innovation
    rate = rate + np.where(agile, maneuver_gain[1], gain[1]) * innovation
    quiet_force = quiet[0] + dt_s * quiet[1]
    quiet_innovation = z - quiet_force
    new_quiet = np.array([quiet_force + gain[0] * quiet_innovation, quiet[1] + gain[1] * quiet_innovation])
    new_contact = np.where(contact, force > contact_off_n, force > contact_on_n)
    next_force = np.maximum(force + dt_s * rate, 0.0)
    predicted = np.maximum(force + horizon_ticks * dt_s * new_quiet[1], 0.0)
    return np.array([force, rate]), new_quiet, new_contact, next_force, predicted


def convex_hull(points: Array) -> Array:
    """Counter-clockwise convex hull (m, 2) of a few 2-D points (n, 2), monotone chain."""
    pts = sorted(map(tuple, np.asarray(points, dtype=float).tolist()))
    if len(pts) < 3:
        return np.array(pts).reshape(-1, 2)

    def turn(o: tuple, a: tuple, b: tuple) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple] = []
    upper: list[tuple] = []
    for p in pts:
        while len(lower) >= 2 and turn(lower[-2], lower[-1], p) <= 0.0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and turn(upper[-2], upper[-1], p) <= 0.0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def edge_distances(point: Array, hull: Array) -> Array:
    """Signed distance (m,) from a point to each edge of a counter-clockwise hull (m, 2): positive inside."""
    a = hull
    b = np.concatenate([hull[1:], hull[:1]])
    edge = b - a
    length = np.hypot(edge[:, 0], edge[:, 1])
    rel = np.asarray(point, dtype=float) - a
    return (edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0]) / length


def margin(point: Array | None, hull: Array, reference_m: float) -> float:
    """Eq (25): min edge distance of ``point`` to a convex ``hull`` (m, 2) over H, clipped to [0, 1].

    0 with no ZMP, a hull of fewer than three vertices or no reference.
    """
    if point is None or len(hull) < 3 or reference_m <= 0.0:
        return 0.0
    return min(max(float(edge_distances(point, hull).min()) / reference_m, 0.0), 1.0)


def zmp_from_forces(feet_xy: Array, force_z_n: Array) -> Array | None:
    """Eq (24): centre of pressure sum x_i F_i / sum F_i (None when the feet carry nothing)."""
    f = np.maximum(force_z_n, 0.0)
    total = float(f.sum())
    if total <= 1e-6:
        return None
    return (feet_xy * f[:, None]).sum(axis=0) / total


# A pattern whose nominal COG lies less than this fraction of its inradius inside is scored
# against the inradius: a COG on (or beyond) an edge of the nominal polygon is no reference.
REFERENCE_FLOOR = 0.5


def inradius_m(hull: Array) -> float:
    """Largest min edge distance of any point in a counter-clockwise convex hull (m, 2) [m] (an LP:
    maximise r subject to r <= h_j(x) for every edge j; h_j linear in x)."""
    if len(hull) < 3:
        return 0.0
    a, b = hull, np.roll(hull, -1, axis=0)
    edge = b - a
    length = np.hypot(edge[:, 0], edge[:, 1])
    inward = np.column_stack([-edge[:, 1], edge[:, 0]]) / length[:, None]  # h_j(x) = n_j . (x - a_j)
    # r - n_j . x <= -n_j . a_j
    a_ub = np.column_stack([-inward, np.ones(len(hull))])
    b_ub = -np.einsum("ij,ij->i", inward, a)
    result = linprog([0.0, 0.0, -1.0], A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * 3, method="highs")
    return float(result.x[2]) if result.success else 0.0


def reference_margin_m(geom: RobotGeometry, legs: frozenset[int]) -> float:
    """H of a support pattern: nominal COG projection to the nearest edge of the nominal polygon of ``legs``,
    or the polygon's inradius where the nominal COG is not well inside (see the module docstring)."""
    if len(legs) < 3:
        return 0.0
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    feet = p0 + geom.nominal_feet_in_body
    cog = cog_world(geom, p0, np.eye(3), body_ik(geom, p0, np.eye(3), feet))[:2]
    hull = convex_hull(feet[sorted(legs), :2])
    nominal = float(edge_distances(cog, hull).min())
    best = inradius_m(hull)
    return nominal if nominal >= REFERENCE_FLOOR * best else best


def reference_margins(geom: RobotGeometry) -> tuple[float, ...]:
    """H of every support pattern, by bit mask (bit i: leg i; 0 below three legs), computed once per geometry:
    a linear program each, so never inside the tick."""
    cache = geom.__dict__
    if "_reference_margins" not in cache:
        cache["_reference_margins"] = tuple(reference_margin_m(geom, _LEGS_OF_MASK[m]) for m in range(1 << N_LEGS))
    return cache["_reference_margins"]


@dataclass(frozen=True)
class StabilityEstimate:
    """The observer's output for one tick (world frame, metres and newtons)."""

    force_filtered_n: Array  # (6,)
    force_rate_n_per_s: Array  # (6,)
    force_next_n: Array  # (6,) predicted one tick ahead
    force_predicted_n: Array  # (6,) predicted ``horizon_s`` ahead
    contact: tuple[bool, ...]
    support_polygon_w_m: Array  # (m, 2) counter-clockwise hull of the feet in contact
    zmp_w_m: Array | None  # eq (24), filtered forces
    zmp_predicted_w_m: Array | None
    margin: float  # eq (25)
    margin_predicted: float
    reference_margin_m: float  # H of the current support pattern
    total_force_n: float  # sum of the filtered vertical forces


class StabilityObserver:
    """Thin stateful block around the pure functions above."""

    def __init__(self, geom: RobotGeometry, config: ObserverConfig | None = None, *, dt_s: float = 0.002) -> None:
        self.geom = geom
        self.config = config or ObserverConfig()
        self.dt_s = dt_s
        cfg = self.config
        gain, self.prior_covariance = steady_state_gain(dt_s, cfg.force_noise_n, cfg.force_accel_psd)
        agile, _ = steady_state_gain(dt_s, cfg.force_noise_n, cfg.maneuver_accel_psd)
        self.gain, self.maneuver_gain = gain[:, 0], agile[:, 0]
        # expected innovation spread of the quiet model: sqrt(H P- H^T + R)
        self.innovation_std_n = math.sqrt(self.prior_covariance[0, 0] + cfg.force_noise_n**2)
        self.horizon_ticks = max(1, round(self.config.horizon_s / dt_s))
        self._x = np.zeros((2, N_LEGS))
        self._quiet = np.zeros((2, N_LEGS))  # the same feet through the quiet model alone
        self._contact = np.zeros(N_LEGS, dtype=bool)
        self._started = False
        self._reference_by_mask = reference_margins(geom)
        self.maneuver_threshold_n = cfg.maneuver_sigma * self.innovation_std_n

    def reference(self, legs: frozenset[int]) -> float:
        """H of a support pattern (:func:`reference_margins`)."""
        return self._reference_by_mask[sum(1 << leg for leg in legs)]

    def _reference_of_mask(self, mask: int) -> float:
        """:meth:`reference` of the legs in a bit mask (bit i: leg i)."""
        return self._reference_by_mask[mask]

    def reset(self, force_z_n: Array | None = None) -> None:
        self._x = np.zeros((2, N_LEGS))
        if force_z_n is not None:
            self._x[0] = force_z_n
        self._quiet = self._x.copy()
        self._contact = self._x[0] > self.config.contact_on_n
        self._started = force_z_n is not None

    def update(self, force_z_n: Array, feet_w_m: Array) -> StabilityEstimate:
        """One tick: measured vertical foot forces (6,) and foot positions (6, 3) -> estimate.

        Eq (26) predict, then the steady-state correction (the agile gain during a manoeuvre); the horizon
        prediction extrapolates the quiet model's trend (a rate caught mid-manoeuvre, carried 20 ms ahead,
        would send the predicted ZMP across the polygon at every touch-down). The predicted ZMP weighs the
        feet in contact by their predicted forces over the current polygon (a linear extrapolation through
        a touch-down would otherwise "lift" the other feet). Compiled: backend.control.stability_kernels.
        """
        z = np.asarray(force_z_n, dtype=float)
        if not self._started:
            self.reset(z)
        cfg = self.config
        force, rate, next_force, predicted = np.empty((4, N_LEGS))
        mask = filter_forces(
            self._x,
            self._quiet,
            self._contact,
            z,
            self.gain,
            self.maneuver_gain,
            self.dt_s,
            self.maneuver_threshold_n,
            cfg.contact_on_n,
            cfg.contact_off_n,
            self.horizon_ticks,
            force,
            rate,
            next_force,
            predicted,
        )
        reference = self._reference_of_mask(mask)
        hull, zmps = np.empty((N_LEGS, 2)), np.empty((2, 2))
        n_hull, flags, eta, eta_pred = support_margin(
            np.asarray(feet_w_m, dtype=float), self._contact, force, predicted, reference, hull, zmps
        )
        return StabilityEstimate(
            force_filtered_n=force,
            force_rate_n_per_s=rate,
            force_next_n=next_force,
            force_predicted_n=predicted,
            contact=_CONTACT_OF_MASK[mask],
            support_polygon_w_m=hull[:n_hull],
            zmp_w_m=zmps[0] if flags & ZMP_PRESENT else None,
            zmp_predicted_w_m=zmps[1] if flags & ZMP_PREDICTED_PRESENT else None,
            margin=eta,
            margin_predicted=eta_pred,
            reference_margin_m=reference,
            total_force_n=float(force.sum()),
        )


# per contact bit mask (bit i: leg i), the legs in contact and the contact tuple
_LEGS_OF_MASK = tuple(frozenset(leg for leg in range(N_LEGS) if mask >> leg & 1) for mask in range(1 << N_LEGS))
_CONTACT_OF_MASK = tuple(tuple(bool(mask >> leg & 1) for leg in range(N_LEGS)) for mask in range(1 << N_LEGS))
