"""Compliance controller: one impedance per foot on the planned foot position, paper eqs (18)-(20).

    (18) Md dX'' + Bd dX' + Kd dX = dF          (Md, Bd, Kd diagonal: x, y, z)
    (19) dX(s) = dF(s) / (Md s^2 + Bd s + Kd)
    (20) commanded foot = planned foot + dX

Sign: F is the ground's force on the foot (world frame, as ``SensorFrame``
reports it) and dF = F_measured - F_desired (the paper's dF = Fd - Fact with F
the foot's force on the ground: the same quantity). An unexpected upward
ground force gives dX > 0 in z: the foot retracts.

Discretisation at the control tick is the exact zero-order hold of (18): with
state s = (dX, dX'), s(k+1) = Ad s(k) + Bd dF(k), Ad = exp(A dt), Bd = the
integral of exp(A t) b over one tick, A = [[0, 1], [-Kd/Md, -Bd/Md]],
b = (0, 1/Md). Its step response equals the analytic second-order response at
every tick (tested), and it is stable for every stable (Md, Bd, Kd).

Desired force per phase: swing zero (any force is unexpected); stance the
measured force itself (dF = 0: a support's offset relaxes with the impedance's
own dynamics instead of chasing its load).

Stance load limit (blind walking only; off in the carrying gaits and on a
map, ``update(..., limit_loads=False)``): the tracked value is capped at
``load_limit_ratio`` times the foot's largest static share of the weight over
the support sets of its gait (:func:`largest_shares_n`); above the cap the
foot gives way to the excess. The cap rises to any load the foot has held for
``load_limit_follow_s``, so it acts on sudden overloads only.

Stance load sharing (:meth:`ComplianceController.share_load`): a support that
has stood for ``load_settle_s`` moves up at ``load_share_rate_m_per_n_s`` per
newton above its least-squares share of the measured total and centre of
pressure (:func:`load_shares_n`), down per newton below; level is the posture
block's job (:mod:`backend.control.posture`).

Touch-downs: a swing foot on its way down whose contact the observer reports
has touched down; the block hands where it is to the planner, re-bases the
impedance offset (no jump in the command) and zeroes its rate (no rebound).
Where it is (leg odometry, when an attitude is given): the body position that
puts the supporting feet on their footholds, p = median_j (foothold_j - R f_j)
per axis, then p + R f_leg; without an attitude (on a map), the commanded
pose. The measurements behind these choices are in docs/performance.md
("Compliance: the measurements behind the design").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import expm

from backend.control.compliance_kernels import (
    compliant_feet,
    desired_forces,
    impedance_step,
    largest_shares,
    share_load_step,
)
from backend.control.feasibility import yaw_rotation
from backend.control.gaits import PHASE_TABLES, LegPhase
from backend.control.planner import PlannedState
from backend.control.posture import leveled_rotation
from backend.params import tunable, validate
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.kernels import constants_of, fk_feet_leg, raise_for_status
from robot_model.kinematics import FK_MAX_ITER, FK_TOL_M, body_fk, nominal_feet_in_leg_frames
from robot_model.rotations import Array


@dataclass(frozen=True, kw_only=True)
class ComplianceConfig:
    """Diagonal impedance of every foot (eq 18), its limits, and how far a swing reaches for the ground.

    Defaults: z is overdamped (natural frequency sqrt(Kd/Md) = 45 rad/s, damping ratio 2.2) and
    yields ~1 mm per 8 N; x-y are 2.5x stiffer (the legs' sideways servo stiffness is already low).
    """

    enabled: bool = True
    mass_xy_kg: float = tunable(10.0, 0.5, 200.0, 0.5, "kg")
    mass_z_kg: float = tunable(4.0, 0.5, 200.0, 0.5, "kg")
    damping_xy_n_s_per_m: float = tunable(2000.0, 10.0, 1e5, 10.0, "N s/m")
    damping_z_n_s_per_m: float = tunable(800.0, 10.0, 1e5, 10.0, "N s/m")
    stiffness_xy_n_per_m: float = tunable(20000.0, 100.0, 1e6, 100.0, "N/m")
    stiffness_z_n_per_m: float = tunable(8000.0, 100.0, 1e6, 100.0, "N/m")
    max_offset_xy_m: float = tunable(0.03, 0.0, 0.1, 0.005, "m")
    max_offset_z_m: float = tunable(0.08, 0.0, 0.15, 0.005, "m")
    # Swings end this far below the expected ground, so a foot meets flat ground before its swing
    # ends (Kd * depth = 120 N > the observer's 40 N contact threshold) and the impedance softens it.
    landing_depth_m: float = tunable(0.015, 0.0, 0.05, 0.001, "m")
    # Stance load sharing (module docstring): a support foot moves up at this rate per newton it carries
    # above its share (down per newton below); 0 switches it off. With ~2e5 N/m of leg and ground under a
    # foot, 5e-5 m/(N s) closes the loop at ~10 rad/s.
    load_share_rate_m_per_n_s: float = tunable(5e-5, 0.0, 5e-4, 1e-5, "m/(N s)")
    max_load_offset_m: float = tunable(0.01, 0.0, 0.08, 0.005, "m")
    load_release_s: float = tunable(0.2, 0.02, 2.0, 0.02, "s")  # time constant of a lifted foot's release
    # A support shares load (or reaches down) only once it has stood (or hung) this long: the tripod's
    # swap and a foot seating on a brick are transients the slow loop must not chase.
    load_settle_s: float = tunable(0.1, 0.0, 1.0, 0.01, "s")
    # Stance load limit (module docstring): a support yields to the load it carries above this many times
    # the most it carries standing still in a support set of its gait (the 5 % covers the body's own sway).
    load_limit: bool = True
    load_limit_ratio: float = tunable(1.05, 1.0, 3.0, 0.01, "x share")
    # ... or above the foot's own load held this long (a low-pass time constant), whichever is higher: the
    # limit is for the sudden overloads; a foot that stays loaded above its share (six feet on uneven
    # ground) carries it on its servo again, and does not keep giving way.
    load_limit_follow_s: float = tunable(0.5, 0.05, 5.0, 0.05, "s")

    def __post_init__(self) -> None:
        validate(self)

    @property
    def mass_kg(self) -> Array:
        return np.array([self.mass_xy_kg, self.mass_xy_kg, self.mass_z_kg])

    @property
    def damping_n_s_per_m(self) -> Array:
        return np.array([self.damping_xy_n_s_per_m, self.damping_xy_n_s_per_m, self.damping_z_n_s_per_m])

    @property
    def stiffness_n_per_m(self) -> Array:
        return np.array([self.stiffness_xy_n_per_m, self.stiffness_xy_n_per_m, self.stiffness_z_n_per_m])

    @property
    def max_offset_m(self) -> Array:
        return np.array([self.max_offset_xy_m, self.max_offset_xy_m, self.max_offset_z_m])


def discretise_impedance(
    mass_kg: float, damping_n_s_per_m: float, stiffness_n_per_m: float, dt_s: float
) -> tuple[Array, Array]:
    """Exact zero-order-hold discretisation of eq (18) for one axis: (Ad (2, 2), Bd (2,)).

    s(k+1) = Ad s(k) + Bd dF(k), s = (dX [m], dX' [m/s]), dF [N] held over the tick.
    """
    values = {"mass_kg": mass_kg, "damping_n_s_per_m": damping_n_s_per_m, "stiffness_n_per_m": stiffness_n_per_m}
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"impedance {name} must be a positive finite number, got {value!r}")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"impedance tick must be a positive number of seconds, got {dt_s!r}")
    augmented = np.zeros((3, 3))  # expm([[A, b], [0, 0]] dt) = [[Ad, Bd], [0, 1]]
    augmented[0, 1] = 1.0
    augmented[1, 0] = -stiffness_n_per_m / mass_kg
    augmented[1, 1] = -damping_n_s_per_m / mass_kg
    augmented[1, 2] = 1.0 / mass_kg
    phi = expm(augmented * dt_s)
    return phi[:2, :2], phi[:2, 2]


def step_response_m(
    force_n: float, mass_kg: float, damping_n_s_per_m: float, stiffness_n_per_m: float, t_s: Array
) -> Array:
    """Analytic response of eq (18) from rest to a force step: dX(t) [m] (under-, critically or over-damped)."""
    t = np.asarray(t_s, dtype=float)
    omega = math.sqrt(stiffness_n_per_m / mass_kg)
    zeta = damping_n_s_per_m / (2.0 * math.sqrt(stiffness_n_per_m * mass_kg))
    static = force_n / stiffness_n_per_m
    if abs(zeta - 1.0) < 1e-9:
        return static * (1.0 - np.exp(-omega * t) * (1.0 + omega * t))
    if zeta < 1.0:
        wd = omega * math.sqrt(1.0 - zeta**2)
        decay = np.exp(-zeta * omega * t)
        return static * (1.0 - decay * (np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * t)))
    root = math.sqrt(zeta**2 - 1.0)
    s1, s2 = -omega * (zeta - root), -omega * (zeta + root)  # both real and negative
    return static * (1.0 + (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s1 - s2))


def _set_shares(xy: Array, mask: Array, cog_xy_m: Array, total_n: float) -> tuple[Array, Array]:
    """The statics of :func:`static_shares_n` for k support sets at once, each a row of ``mask`` (k, n)
    over the feet ``xy`` (n, 2): (loads (k, n), zero off the set; valid (k,): three feet or more, not on
    a line)."""
    weights = mask.astype(float)
    count = np.maximum(weights.sum(axis=1), 1.0)  # (k,)
    centroid = weights @ xy / count[:, None]  # (k, 2)
    dx = xy[None, :, 0] - centroid[:, 0:1]  # (k, n)
    dy = xy[None, :, 1] - centroid[:, 1:2]
    sxx, syy, sxy = (weights * dx * dx).sum(axis=1), (weights * dy * dy).sum(axis=1), (weights * dx * dy).sum(axis=1)
    det = sxx * syy - sxy * sxy
    valid = (weights.sum(axis=1) >= 3) & (det > 1e-9 * (sxx + syy) ** 2)
    det = np.where(valid, det, 1.0)
    mx, my = total_n * (float(cog_xy_m[0]) - centroid[:, 0]), total_n * (float(cog_xy_m[1]) - centroid[:, 1])
    lx, ly = (syy * mx - sxy * my) / det, (sxx * my - sxy * mx) / det
    return weights * (total_n / count[:, None] + dx * lx[:, None] + dy * ly[:, None]), valid


def static_shares_n(feet_xy_m: Array, cog_xy_m: Array, total_n: float) -> Array | None:
    """The vertical loads (n,) [N] on support feet at ``feet_xy_m`` (n, 2) that hold ``total_n`` with its
    centre at ``cog_xy_m`` (2,): statics, sum F_i = W and sum F_i (p_i - c) = 0, solved for the least-norm
    loads (for three feet the only ones). None for fewer than three feet or feet on a line.

    With p_i about the feet's centroid p and S = sum p_i p_i^T (2 x 2):
    F_i = W / n + p_i^T S^-1 W (c - p)."""
    xy = np.asarray(feet_xy_m, dtype=float)
    shares, valid = _set_shares(xy, np.ones((1, len(xy)), dtype=bool), cog_xy_m, total_n)
    return shares[0] if valid[0] else None


def load_shares_n(feet_xy_m: Array, force_z_n: Array) -> Array:
    """Each support foot's share of the vertical load (n,): the least-squares (minimum-norm) forces with
    the same total and the same centre of pressure as ``force_z_n`` over feet at ``feet_xy_m`` (n, 2),
    which is :func:`static_shares_n` at the measured centre of pressure. The difference from the measured
    forces lies in the null space of the balance equations: moving the feet to remove it squeezes load
    from one foot to another without pushing the body. Three feet or fewer (or feet on a line) carry a
    determinate load: returned unchanged.

    With A the balance rows (1, x_i, y_i) about the feet's centroid, the shares are A^T (A A^T)^-1 A f;
    A A^T = diag(n, S) with S the feet's 2 x 2 second moment, so they come in closed form:
    F_i = mean(f) + (x_i, y_i) S^-1 sum_j (x_j, y_j) f_j. Solved here on plain floats, not through the
    masked solve of :func:`static_shares_n`: it runs every tick, in 12 us against 26 us."""
    f = np.asarray(force_z_n, dtype=float)
    if f.size <= 3:
        return f.copy()
    xy = np.asarray(feet_xy_m, dtype=float)
    xy = xy - xy.mean(axis=0)
    sxx, syy, sxy = float(xy[:, 0] @ xy[:, 0]), float(xy[:, 1] @ xy[:, 1]), float(xy[:, 0] @ xy[:, 1])
    det = sxx * syy - sxy * sxy
    if det <= 1e-9 * (sxx + syy) ** 2:
        return f.copy()
    mx, my = float(xy[:, 0] @ f), float(xy[:, 1] @ f)
    lx, ly = (syy * mx - sxy * my) / det, (sxx * my - sxy * mx) / det
    return f.mean() + xy[:, 0] * lx + xy[:, 1] * ly


def largest_shares_n(feet_xy_m: Array, cog_xy_m: Array, total_n: float, support: Array) -> Array:
    """Each foot's largest static share (6,) [N] (:func:`static_shares_n`) over support sets given as
    rows of a mask (k, 6) (sets of fewer than three feet or on a line are skipped): the most it carries
    standing still in any of them, and at least the six feet's mean, W / 6. All sets at once."""
    mask = np.asarray(support, dtype=bool)
    shares, valid = _set_shares(np.asarray(feet_xy_m, dtype=float), mask, cog_xy_m, total_n)
    shares = np.where(mask & valid[:, None], shares, -np.inf)
    return np.maximum(total_n / N_LEGS, shares.max(axis=0))


# per gait, the legs that support in each step of its cycle (PhaseTable.support_legs) as a mask (steps, 6)
SUPPORT_SETS = {
    gait: np.array([[leg in legs for leg in range(N_LEGS)] for legs in table.support_legs])
    for gait, table in PHASE_TABLES.items()
}


_NO_LOAD_LIMIT = np.full(N_LEGS, np.nan)


def _mask(phases: tuple[LegPhase, ...], phase: LegPhase) -> Array:
    """Per leg (6,): whether it is in ``phase``."""
    return np.array([p is phase for p in phases])


def desired_forces_n(phases: tuple[LegPhase, ...], measured_n: Array, limit_z_n: Array | None = None) -> Array:
    """Desired ground force per foot (6, 3): zero in swing; in stance the measured force (tracked), its
    vertical part capped at ``limit_z_n`` (6,) when given (the stance load limit)."""
    stance = np.array([p is LegPhase.STANCE for p in phases])
    desired = np.where(stance[:, None], measured_n, 0.0)
    if limit_z_n is not None:
        desired[:, 2] = np.where(stance, np.minimum(desired[:, 2], limit_z_n), desired[:, 2])
    return desired


class FootImpedance:
    """Eq (18) for six feet and three axes at once, discretised at ``dt_s``; offsets clamped per axis."""

    def __init__(self, config: ComplianceConfig, dt_s: float) -> None:
        self.config = config
        self.dt_s = dt_s
        parts = [
            discretise_impedance(m, b, k, dt_s)
            for m, b, k in zip(config.mass_kg, config.damping_n_s_per_m, config.stiffness_n_per_m, strict=True)
        ]
        # plain per-axis coefficients (3,): the update is a handful of elementwise operations
        self._a = np.array([a for a, _ in parts]).transpose(1, 2, 0)  # (2, 2, 3)
        self._b = np.array([b for _, b in parts]).T  # (2, 3)
        self._a, self._b = np.ascontiguousarray(self._a), np.ascontiguousarray(self._b)
        self._limit = config.max_offset_m
        self.offset_m = np.zeros((N_LEGS, 3))
        self.rate_mps = np.zeros((N_LEGS, 3))

    def reset(self) -> None:
        self.offset_m = np.zeros((N_LEGS, 3))
        self.rate_mps = np.zeros((N_LEGS, 3))

    def update(self, force_error_n: Array) -> tuple[Array, Array]:
        """One tick with dF (6, 3) [N] held over it: returns (dX [m], dX' [m/s]), each (6, 3)."""
        a, b = self._a, self._b
        x, v = self.offset_m, self.rate_mps
        x_new = a[0, 0] * x + a[0, 1] * v + b[0] * force_error_n
        v_new = a[1, 0] * x + a[1, 1] * v + b[1] * force_error_n
        clamped = np.clip(x_new, -self._limit, self._limit)
        hit = clamped != x_new  # at a limit: stop there (no wind-up)
        self.offset_m = clamped
        self.rate_mps = np.where(hit, 0.0, v_new)
        return self.offset_m, self.rate_mps

    def step(self, force_error_n: Array) -> tuple[Array, Array]:
        """:meth:`update` compiled (compliance_kernels.impedance_step), in place on the offsets and rates."""
        impedance_step(self._a, self._b, self._limit, self.offset_m, self.rate_mps, force_error_n)
        return self.offset_m, self.rate_mps

    def rebase(self, leg: int, shift_m: Array) -> None:
        """The planned foot moved by ``shift_m``: move the offset the other way (the command stays) and
        stop it there (a touched-down foot must not keep retracting)."""
        self.offset_m[leg] = np.clip(self.offset_m[leg] - shift_m, -self._limit, self._limit)
        self.rate_mps[leg] = 0.0


@dataclass(frozen=True)
class ComplianceOutput:
    plan: PlannedState  # the plan with the compliant feet (eq 20)
    offset_w_m: Array  # dX (6, 3), plus the stance load offsets in z
    touch_downs: dict[int, Array]  # leg -> actual foot position (planner frame) of feet that touched down


class ComplianceController:
    """Thin stateful block: impedances, desired forces per phase, touch-down detection."""

    def __init__(self, geom: RobotGeometry, config: ComplianceConfig | None = None, *, dt_s: float = 0.002) -> None:
        self.geom = geom
        self.config = config or ComplianceConfig()
        self.impedance = FootImpedance(self.config, dt_s)
        self.dt_s = dt_s
        self.load_offset_z_m = np.zeros(N_LEGS)  # stance load sharing, world z per foot
        self._held_s = np.zeros(N_LEGS)  # how long each support has been in (or out of) contact
        self._held_contact = np.zeros(N_LEGS, dtype=bool)
        self._fk_guess = nominal_feet_in_leg_frames(geom)
        self._steady_load_z_n = np.zeros(N_LEGS)  # each foot's vertical load, low-passed (load_limit_follow_s)
        self._follow = 1.0 - math.exp(-dt_s / self.config.load_limit_follow_s)
        self._weight_n = geom.weight_n

    @property
    def enabled(self) -> bool:
        return self.config.enabled

    def reset(self) -> None:
        self.impedance.reset()
        self.load_offset_z_m = np.zeros(N_LEGS)
        self._held_s = np.zeros(N_LEGS)
        self._held_contact = np.zeros(N_LEGS, dtype=bool)
        self._steady_load_z_n = np.zeros(N_LEGS)

    def share_load(self, plan: PlannedState, force_z_n: Array, contact: tuple[bool, ...]) -> tuple[Array, Array]:
        """One tick of stance load sharing: (offsets, rates) in world z (6,). Supports (stance, not on their
        way down) in contact move toward their share of the load (:func:`load_shares_n`); a support out of
        contact (hanging above the ground) reaches down at the rate a foot with the mean load would (left
        to the shares it could sit at zero: the others' loads shift their centre of pressure away from it,
        measured on springs); other feet let go of their offsets."""
        cfg = self.config
        support = np.fromiter((p is LegPhase.STANCE for p in plan.phases), dtype=bool, count=N_LEGS)
        if plan.landing:
            support &= ~np.asarray(plan.landing, dtype=bool)
        touching = np.asarray(contact, dtype=bool)
        self._held_s = np.where(support & (touching == self._held_contact), self._held_s + self.dt_s, self.dt_s)
        self._held_contact = touching
        settled = support & (self._held_s >= cfg.load_settle_s - 1e-9)  # this tick counts
        standing = settled & touching
        rate = np.where(support, 0.0, -self.load_offset_z_m / cfg.load_release_s)
        if cfg.load_share_rate_m_per_n_s > 0.0 and np.count_nonzero(standing) >= 3:
            f = np.maximum(np.asarray(force_z_n, dtype=float)[standing], 0.0)
            shares = np.maximum(load_shares_n(plan.feet_w_m[standing, :2], f), 0.0)
            rate[standing] = cfg.load_share_rate_m_per_n_s * (f - shares)  # overloaded: up (retract)
            rate[settled & ~touching] = -cfg.load_share_rate_m_per_n_s * float(f.mean())  # hanging: down
        limit = cfg.max_load_offset_m
        new = np.clip(self.load_offset_z_m + rate * self.dt_s, -limit, limit)
        rate = (new - self.load_offset_z_m) / self.dt_s
        self.load_offset_z_m = new
        return new, rate

    def _share_load_compiled(
        self, plan: PlannedState, force_z_n: Array, contact: tuple[bool, ...], stance: Array | None = None
    ) -> tuple[Array, Array]:
        """:meth:`share_load` compiled (compliance_kernels.share_load_step); ``stance``: the legs in stance
        (6,), when known."""
        cfg = self.config
        support = _mask(plan.phases, LegPhase.STANCE) if stance is None else stance.copy()
        if plan.landing:
            support &= ~np.asarray(plan.landing, dtype=bool)
        load, rate = self.load_offset_z_m.copy(), np.empty(N_LEGS)
        share_load_step(
            support,
            np.asarray(contact, dtype=bool),
            force_z_n,
            plan.feet_w_m,
            self._held_s,
            self._held_contact,
            load,
            rate,
            self.dt_s,
            cfg.load_settle_s,
            cfg.load_release_s,
            cfg.load_share_rate_m_per_n_s,
            cfg.max_load_offset_m,
        )
        self.load_offset_z_m = load
        return load, rate

    def update(
        self,
        plan: PlannedState,
        foot_force_w_n: Array,
        contact: tuple[bool, ...],
        actuator_pos_m: Array,
        body_rpy_rad: Array | None = None,
        limit_loads: bool = True,
    ) -> ComplianceOutput:
        """One tick: the plan (after posture), measured ground forces (6, 3), the observer's contacts,
        the encoder extensions (6, 3) and the measured body roll, pitch (yaw) [rad] (None: touched-down
        feet at the commanded body pose, no odometry) -> compliant plan and touch-downs. ``limit_loads``
        False: no stance load limit this tick (the controller walks on a map without it)."""
        forces = np.asarray(foot_force_w_n, dtype=float)
        stance = _mask(plan.phases, LegPhase.STANCE)
        self._steady_load_z_n += self._follow * (forces[:, 2] - self._steady_load_z_n)
        limits = self._load_limits(plan, contact, stance) if limit_loads else None
        limits = _NO_LOAD_LIMIT if limits is None else np.maximum(limits, self._steady_load_z_n)
        desired = np.empty((N_LEGS, 3))
        desired_forces(stance, forces, limits, desired)
        offset, rate = self.impedance.step(forces - desired)
        offset, rate = offset.copy(), rate.copy()
        load, load_rate = self._share_load_compiled(plan, forces[:, 2], contact, stance)
        feet, feet_vel = np.empty((N_LEGS, 3)), np.empty((N_LEGS, 3))
        compliant_feet(plan.feet_w_m, plan.feet_vel_w_mps, offset, rate, load, load_rate, feet, feet_vel)
        compliant = replace(plan, feet_w_m=feet, feet_vel_w_mps=feet_vel)
        landed = [leg for leg in range(N_LEGS) if plan.landing and plan.landing[leg] and contact[leg]]
        if landed and body_rpy_rad is not None:
            supports = plan.feet_w_m.copy()
            supports[:, 2] += load  # the supports stand where they are commanded to
            feet_w = self.measured_feet_w(replace(plan, feet_w_m=supports), actuator_pos_m, contact, body_rpy_rad)
            touch_downs = {leg: feet_w[leg] for leg in landed}
        else:
            touch_downs = {leg: self.actual_foot_w(plan, actuator_pos_m, leg) for leg in landed}
        for leg, foot in touch_downs.items():
            self.impedance.rebase(leg, foot - plan.feet_w_m[leg])
        return ComplianceOutput(compliant, offset, touch_downs)

    def load_limits_n(self, plan: PlannedState, contact: tuple[bool, ...]) -> Array | None:
        """The stance load limit per foot (6,) [N] from the statics (:meth:`update` raises it to a load the
        foot has held for ``load_limit_follow_s``), or None (switched off, or a carrying gait: the payload
        moves the COG, and those gaits plan the COG into their supports themselves). load_limit_ratio x each
        foot's largest static share of the weight (:func:`largest_shares_n`) over the gait's support sets,
        and over the feet standing now (stance, in contact) when they are three (a determinate load: a gait
        standing on four feet with one hanging carries its weight on the three), with the COG over the
        planned body centre (the nominal COG is 1.5 mm ahead of it)."""
        return self._load_limits(plan, contact, _mask(plan.phases, LegPhase.STANCE))

    def _load_limits(self, plan: PlannedState, contact: tuple[bool, ...], stance: Array) -> Array | None:
        """:meth:`load_limits_n` with the legs in stance (6,) given; largest_shares_n compiled."""
        cfg = self.config
        if not cfg.load_limit or PHASE_TABLES[plan.gait].held:
            return None
        standing = stance & np.asarray(contact, dtype=bool)
        shares, body = np.empty(N_LEGS), plan.body_pos_w_m
        use_standing = int(np.count_nonzero(standing)) == 3
        sets = SUPPORT_SETS[plan.gait]
        largest_shares(
            plan.feet_w_m, sets, standing, use_standing, float(body[0]), float(body[1]), self._weight_n, shares
        )
        return cfg.load_limit_ratio * shares

    def actual_foot_w(self, plan: PlannedState, actuator_pos_m: Array, leg: int) -> Array:
        """Eq (1) with the leg FK of the measured extensions, at the commanded body pose (planner frame)."""
        q = np.asarray(actuator_pos_m, dtype=float)[leg : leg + 1]
        foot_leg = np.empty((1, 3))  # leg_fk, compiled
        status = fk_feet_leg(
            q, self._fk_guess[leg : leg + 1], constants_of(self.geom.leg), FK_TOL_M, FK_MAX_ITER, foot_leg
        )
        raise_for_status(status, f"leg {leg + 1} actuator extensions")
        foot_leg = foot_leg[0]
        R0 = plan.body_rot_w
        return plan.body_pos_w_m + R0 @ (self.geom.hip_in_body[leg] + self.geom.R_body_leg[leg] @ foot_leg)

    def measured_feet_w(
        self, plan: PlannedState, actuator_pos_m: Array, contact: tuple[bool, ...], body_rpy_rad: Array
    ) -> Array:
        """Leg odometry (module docstring): every foot (6, 3) in the planner frame, from the encoders' FK,
        the measured roll and pitch, and the body placed so the supporting feet sit on their footholds.
        Without a supporting foot in contact the body is taken at its commanded position."""
        roll, pitch = float(body_rpy_rad[0]), float(body_rpy_rad[1])
        R0 = leveled_rotation(yaw_rotation(plan.body_yaw_rad), roll, pitch)
        relative_w = body_fk(self.geom, np.zeros(3), R0, np.asarray(actuator_pos_m, dtype=float), self._fk_guess)
        support = [leg for leg in range(N_LEGS) if plan.phases[leg] is LegPhase.STANCE and contact[leg]]
        if support:
            body = np.median(plan.feet_w_m[support] - relative_w[support], axis=0)
        else:
            body = plan.body_pos_w_m
        return body + relative_w
