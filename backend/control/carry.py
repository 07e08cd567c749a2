"""Carrying gaits (paper 4.1.2): held legs, payload mass model, COG-shift planning, take-up and put-down.

Carrying with one leg holds a small object (5 kg) at one foot (default leg 1);
carrying with two legs holds a box (15 kg) between the front feet (legs 1, 2).
The other legs walk one at a time as a static crawl: the body moves only while
every walking foot is down, and each move is a **COG shift** that brings the
centre of gravity of robot *and* payload into the support polygon the next
lift leaves, at least ``cog_margin_m`` inside it (a long shift slowed to
``shift_max_accel_mps2``). Then the leg that swings next is unloaded: its foot
rises ``unload_lift_m`` over ``unload_period_s`` while it still touches, so
that its load passes to the others without a jolt; then it swings. The held
feet are fixed in the body frame (their actuators hold still, q_i' = 0) and the
payload moves with them.

COG shift (eqs 10-17). The COG follows a quintic (eq 17) from where it is to
its target, c_d(t). The body velocity that produces it comes from the COG
Jacobian with the support feet fixed and the held legs rigid
(:func:`backend.control.cog_motion.body_velocity_for_cog`, eqs 10-16):

    v0(t) = solve_J(c_d'(t) + k_c (c_d(t) - c(t)))

closed on the mass model's COG c(t) with gain ``cog_gain_per_s`` (the paper's
"track this trajectory strictly using close loop controller"), integrated at
COG_SHIFT_DT_S into a sampled body trajectory. The joint motion then follows
from the body and feet as usual (eqs 3, 7), i.e. from the COG trajectory and
the swing feet.

The mass model with payload and the support polygons are in
:mod:`backend.control.carry_model`.

Taking up (switching into a carrying gait from rest): a COG shift into the
polygon of the feet that stay down, then the held feet rise ``hold_lift_m``
(the lift keeps their mutual distance: the box is rigid). Putting down
(switching out): the held feet are lowered to the ground; the next gait then
steps the feet back to its stance. :func:`carry_refusal` says why a robot
cannot take up a load now (pure: another gait, say stairs, can call it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.control.carry_model import (
    PAYLOAD_ONE_HALF_SIZE_M,
    PAYLOAD_ONE_OFFSET_M,
    PAYLOAD_TWO_HALF_SIZE_M,
    PAYLOAD_TWO_OFFSET_M,
    TWO_LEGS,
    Payload,
    closest_point_in,
    cog_jacobian_with_payload,
    cog_target,
    cog_with_payload,
    shrunk_polygon,
)
from backend.control.cog_motion import body_velocity_for_cog
from backend.control.feasibility import yaw_rotation
from backend.control.gaits import CARRY_GAITS, PHASE_TABLES, Gait, GaitParams, PhaseTable, carry_one_table
from backend.control.trajectory import LandingTrajectory, Quintic, SwingTrajectory
from backend.params import tunable, validate
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.kinematics import body_ik, cross
from robot_model.leg import limit_margins
from robot_model.rotations import Array

__all__ = [  # the models live in carry_model; callers may import them from here
    "CarryConfig",
    "CarryPlanner",
    "Payload",
    "carry_refusal",
    "closest_point_in",
    "cog_jacobian_with_payload",
    "cog_target",
    "cog_with_payload",
    "payload_for",
    "phase_table",
    "shrunk_polygon",
]

QUINTIC_PEAK_ACCEL = 10.0 / math.sqrt(3.0)  # a rest-to-rest quintic over d in T peaks at 5.77 d / T^2
STANCE_TOLERANCE_M = 0.01  # a walking foot this close to its carrying-stance foothold stands there
COG_SHIFT_DT_S = 0.04  # integration step of a COG shift (the control tick interpolates between samples)


@dataclass(frozen=True, kw_only=True)
class CarryConfig:
    """Tunables of the carrying gaits, their payloads and the take-up checks."""

    held_leg: int = 0  # carrying with one leg: which leg (index 0..5, legs 1..6) holds the object
    payload_one_kg: float = tunable(5.0, 0.0, 20.0, 0.5, "kg")
    payload_two_kg: float = tunable(15.0, 0.0, 30.0, 0.5, "kg")
    hold_lift_m: float = tunable(0.12, 0.04, 0.16, 0.01, "m")  # held feet this far above the ground
    # The COG this far inside the support polygon when a leg lifts. Measured: at 4 cm the farthest support
    # of a triangle carries ~25 N (its contact flickers and its foot slides); 7 cm is beyond the reach here.
    cog_margin_m: float = tunable(0.06, 0.0, 0.12, 0.005, "m")
    # taking up: further inside, so that every foot left down keeps a share of the load
    take_up_margin_m: float = tunable(0.08, 0.0, 0.15, 0.005, "m")
    # COG shifts: small ones with one leg held (the five-leg polygons are wide), large ones with two
    shift_period_one_s: float = tunable(0.6, 0.3, 4.0, 0.1, "s")
    shift_period_two_s: float = tunable(1.2, 0.4, 4.0, 0.1, "s")
    lift_period_s: float = tunable(1.5, 0.5, 4.0, 0.1, "s")
    # Before a walking leg swings it is unloaded: its foot rises this much, slowly, so that its load passes to
    # the others without a jolt (measured: a quick lift-off sent the ZMP ~5 cm toward the triangle's edge).
    unload_lift_m: float = tunable(0.01, 0.0, 0.03, 0.002, "m")
    unload_period_s: float = tunable(0.4, 0.1, 2.0, 0.05, "s")
    cog_gain_per_s: float = tunable(10.0, 0.0, 40.0, 1.0, "1/s")  # closed loop on the model COG
    # A long COG shift takes longer: its quintic's peak acceleration (5.77 d / T^2) stays below this, so the
    # ZMP leads the COM by at most a h / g (~2.5 cm). Measured: re-centring 27 cm in 1.2 s after a stop put
    # the ZMP on the front edge (the rear legs unloaded).
    shift_max_accel_mps2: float = tunable(0.3, 0.05, 2.0, 0.05, "m/s^2")
    # Carrying with two legs: the walking feet stand this much further forward relative to the body
    # (the payload pulls the COG forward; legs 3..6 alone have the middle feet's line as front edge):
    # The COG must go round the crossing of the support quadrilateral's diagonals, ~0.3 m behind the hips'
    # centre with the nominal footholds: beyond the body's reach over fixed feet (~0.2 m).
    two_middle_forward_m: float = tunable(0.25, 0.0, 0.35, 0.01, "m")
    two_rear_forward_m: float = tunable(0.35, 0.0, 0.45, 0.01, "m")
    # take-up checks (carry_refusal)
    level_tolerance_m: float = tunable(0.02, 0.005, 0.1, 0.005, "m")  # spread of the feet heights
    tilt_limit_deg: float = tunable(3.0, 0.5, 10.0, 0.5, "deg")
    min_margin: float = tunable(0.3, 0.0, 0.9, 0.05)  # measured margin needed to start a take-up
    rest_speed_mps: float = tunable(0.01, 0.001, 0.05, 0.001, "m/s")

    def __post_init__(self) -> None:
        validate(self)
        carry_one_table(self.held_leg)  # ValueError for a bad index

    def shift_period_s(self, gait: Gait, distance_m: float = 0.0) -> float:
        """A COG shift's duration: the gait's period, longer for a shift of ``distance_m`` that would accelerate
        more than ``shift_max_accel_mps2``."""
        period = self.shift_period_one_s if gait is Gait.CARRY_ONE else self.shift_period_two_s
        return max(period, math.sqrt(QUINTIC_PEAK_ACCEL * distance_m / self.shift_max_accel_mps2))


def phase_table(gait: Gait, config: CarryConfig) -> PhaseTable:
    """The phase table of a carrying gait (carrying with one leg holds ``config.held_leg``)."""
    if gait is Gait.CARRY_ONE:
        return carry_one_table(config.held_leg)
    return PHASE_TABLES[gait]


def payload_for(gait: Gait, config: CarryConfig) -> Payload:
    """The object a carrying gait holds (what the mass model and the simulation both use)."""
    if gait is Gait.CARRY_ONE:
        return Payload(config.payload_one_kg, (config.held_leg,), PAYLOAD_ONE_OFFSET_M, PAYLOAD_ONE_HALF_SIZE_M)
    if gait is Gait.CARRY_TWO:
        return Payload(config.payload_two_kg, TWO_LEGS, PAYLOAD_TWO_OFFSET_M, PAYLOAD_TWO_HALF_SIZE_M)
    raise ValueError(f"{gait.value} is not a carrying gait")


# --- trajectories -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BodyFixedFoot:
    """A held foot: fixed at ``foot_in_body_m`` (3,) in the body frame while the body follows ``body``."""

    body: object  # a body trajectory: (tau) -> (x, y, z, yaw) position, rate, acceleration
    foot_in_body_m: Array
    duration_s: float

    def __call__(self, t_s: float) -> tuple[Array, Array]:
        pos, vel, _ = self.body(t_s)  # type: ignore[operator]
        r = yaw_rotation(float(pos[3])) @ self.foot_in_body_m
        w = np.array([0.0, 0.0, vel[3]])
        return pos[:3] + r, vel[:3] + cross(w, r)

    @property
    def end_w_m(self) -> Array:
        return self(self.duration_s)[0]


class CogShiftTrajectory:
    """Body (x, y, z, yaw) that makes the model COG follow a quintic to ``target_xy`` (module docstring).

    Sampled at COG_SHIFT_DT_S on construction; evaluation interpolates linearly. ``planned_cog(t)``
    is the quintic c_d(t) (horizontal), ``model_cog`` the COG the model reaches at each sample.
    """

    def __init__(
        self,
        geom: RobotGeometry,
        body_start: Array,
        feet_w_m: Array,
        held_in_body_m: dict[int, Array],
        payload: Payload | None,
        target_xy: Array,
        duration_s: float,
        gain_per_s: float,
    ) -> None:
        self.duration_s = float(duration_s)
        n = max(2, math.ceil(self.duration_s / COG_SHIFT_DT_S))
        self.times_s = np.linspace(0.0, self.duration_s, n + 1)
        body = np.array(body_start, dtype=float)
        R0 = yaw_rotation(float(body[3]))
        rigid = frozenset(held_in_body_m)
        feet = np.array(feet_w_m, dtype=float)

        def feet_at(p0: Array) -> Array:
            out = feet.copy()
            for leg, r in held_in_body_m.items():
                out[leg] = p0 + R0 @ r
            return out

        c0 = cog_with_payload(geom, body[:3], R0, feet_at(body[:3]), payload)
        self.start_cog_xy = c0[:2].copy()
        self.target_xy = np.asarray(target_xy, dtype=float)
        self._cog = Quintic.rest_to_rest(c0[:2], self.target_xy, self.duration_s)
        positions, velocities, model = [], [], []
        dt = self.times_s[1] - self.times_s[0]
        offset = np.zeros(3) if payload is None else R0 @ np.array(payload.offset_body_m)
        for t in self.times_s:
            p0 = body[:3]
            feet_now = feet_at(p0)
            c = cog_with_payload(geom, p0, R0, feet_now, payload)
            c_d, c_d_rate, _ = self._cog(t)
            wanted = np.zeros(3)
            wanted[:2] = c_d_rate + gain_per_s * (c_d - c[:2])
            v0 = body_velocity_for_cog(
                geom,
                p0,
                R0,
                body_ik(geom, p0, R0, feet_now),
                feet_now,
                np.zeros((N_LEGS, 3)),
                wanted,
                rigid_legs=rigid,
                payload_kg=0.0 if payload is None else payload.mass_kg,
                grip_legs=() if payload is None else payload.legs,
                grip_offset_w_m=offset,
                horizontal_only=True,
            )
            positions.append(body.copy())
            velocities.append(np.array([v0[0], v0[1], 0.0, 0.0]))
            model.append(c[:2])
            body = body + dt * velocities[-1]
        self._pos = np.array(positions)
        self._vel = np.array(velocities)
        self._vel[-1] = 0.0  # rest at the end (the quintic's rate is zero there; the residual is ~mm/s)
        self._acc = np.gradient(self._vel, self.times_s, axis=0)
        self.model_cog_xy = np.array(model)

    def __call__(self, t_s: float) -> tuple[Array, Array, Array]:
        t = min(max(t_s, 0.0), self.duration_s)
        k = min(int(t / (self.times_s[1] - self.times_s[0])), len(self.times_s) - 2)
        f = (t - self.times_s[k]) / (self.times_s[k + 1] - self.times_s[k])
        pos = (1 - f) * self._pos[k] + f * self._pos[k + 1]
        vel = (1 - f) * self._vel[k] + f * self._vel[k + 1]
        acc = (1 - f) * self._acc[k] + f * self._acc[k + 1]
        return pos, vel, acc

    def planned_cog(self, t_s: float) -> Array:
        """c_d(t) (2,) [m]: the planned COG ground projection."""
        return self._cog(t_s)[0]


def still_body(body_pos: Array, duration_s: float) -> Quintic:
    """A body at rest at (x, y, z, yaw) for ``duration_s``."""
    return Quintic.rest_to_rest(body_pos, body_pos, duration_s)


# --- refusal ---------------------------------------------------------------------------------------


def take_up_target(
    geom: RobotGeometry, body_pos: Array, feet_w_m: Array, payload: Payload, lift_m: float, margin_m: float
) -> tuple[Array | None, Array, dict[int, Array]]:
    """(COG target (2,) or None, COG now with the load lifted (3,), held feet in the body frame after the lift).

    The target is the point ``margin_m`` inside the polygon of the feet that stay down nearest to the
    COG the robot would have with the load lifted where it stands.
    """
    R0 = yaw_rotation(float(body_pos[3]))
    p0 = np.asarray(body_pos[:3], dtype=float)
    feet = np.asarray(feet_w_m, dtype=float)
    held = hold_pose(geom, p0, R0, feet, payload.legs, lift_m)
    lifted = feet.copy()
    for leg, r in held.items():
        lifted[leg] = p0 + R0 @ r
    c_lifted = cog_with_payload(geom, p0, R0, lifted, payload)
    supports = frozenset(range(N_LEGS)) - set(payload.legs)
    return cog_target(feet[:, :2], supports, c_lifted[:2], margin_m), c_lifted, held


def hold_pose(
    geom: RobotGeometry, p0: Array, R0: Array, feet_w_m: Array, legs: tuple[int, ...], lift_m: float
) -> dict[int, Array]:
    """Held feet in the body frame: the feet as they stand now, all moved by one vector (the load is rigid)
    toward their nominal footholds and ``lift_m`` up."""
    in_body = (np.asarray(feet_w_m, dtype=float)[list(legs)] - p0) @ R0
    goal = geom.nominal_feet_in_body[list(legs)] + [0.0, 0.0, lift_m]
    shift = (goal - in_body).mean(axis=0)
    return {leg: in_body[k] + shift for k, leg in enumerate(legs)}


def carry_refusal(
    geom: RobotGeometry,
    gait: Gait,
    *,
    current_gait: Gait,
    body_pos_w_m: Array,
    body_yaw_rad: float,
    body_speed_mps: float,
    swinging: bool,
    body_rpy_rad: Array,
    feet_w_m: Array,
    margin: float | None,
    config: CarryConfig,
    stroke_margin_m: float = 0.008,
    on_stairs: bool = False,
) -> str | None:
    """Why the robot cannot take up a load for ``gait`` now, or None. Pure (no state): a planner, the
    controller or another gait (stairs) can ask it.

    Refused: another carrying gait is active (put the load down first), the robot stands on stairs
    (``on_stairs``: feet on different treads or the body pitched), the robot is moving or a foot
    swings, the body is tilted or the feet are not on level ground, the measured margin is low, or
    lifting the held legs would leave the COG (with the load) outside the polygon of the remaining feet
    by less than the margin, even after a reachable body shift.
    """
    if gait not in CARRY_GAITS or gait == current_gait:
        return None
    if current_gait in CARRY_GAITS:
        return f"already carrying ({current_gait.value}): put the load down first"
    if on_stairs:  # first: stopping would not help
        return "robot is on stairs (feet on different treads or the body pitched): leave the stairs first"
    if swinging or body_speed_mps > config.rest_speed_mps:
        return f"robot is moving ({body_speed_mps:.2f} m/s{', a foot swings' if swinging else ''}): stop first"
    tilt = math.degrees(max(abs(float(body_rpy_rad[0])), abs(float(body_rpy_rad[1]))))
    if tilt > config.tilt_limit_deg:
        return f"body tilted {tilt:.1f} deg (more than {config.tilt_limit_deg:.1f}): not on level ground"
    feet = np.asarray(feet_w_m, dtype=float)
    spread = float(np.ptp(feet[:, 2]))
    if spread > config.level_tolerance_m:
        return f"feet heights differ by {spread:.3f} m (more than {config.level_tolerance_m:.3f}): not level"
    if margin is None or margin < config.min_margin:
        shown = "unknown" if margin is None else f"{margin:.2f}"
        return f"stability margin {shown} is below {config.min_margin:.2f}"
    payload = payload_for(gait, config)
    body = np.array([*np.asarray(body_pos_w_m, dtype=float)[:3], float(body_yaw_rad)])
    target, c_lifted, held = take_up_target(geom, body, feet, payload, config.hold_lift_m, config.take_up_margin_m)
    legs = ", ".join(str(leg + 1) for leg in payload.legs)
    if target is None:
        return f"the feet left down when legs {legs} lift enclose no point {config.take_up_margin_m:.2f} m inside"
    # body shift for the COG shift (to first order the COG moves with the body; the legs lag, see cog_motion)
    R0 = yaw_rotation(float(body_yaw_rad))
    p_end = body[:3].copy()
    p_end[:2] += 1.3 * (target - c_lifted[:2])
    end_feet = feet.copy()
    for leg, r in held.items():
        end_feet[leg] = p_end + R0 @ r
    margins = limit_margins(body_ik(geom, p_end, R0, end_feet))
    if not (margins[:, :3].min() >= stroke_margin_m and margins[:, 3:].min() >= 0.0):  # NaN: out of reach
        shift = float(np.hypot(*(target - c_lifted[:2])))
        return f"lifting legs {legs} needs a {shift:.2f} m COG shift the legs cannot reach"
    return None


# --- the carrying planner --------------------------------------------------------------------------


@dataclass(frozen=True)
class CarrySegment:
    """One planned step of a carrying gait, for the gait planner to wrap and check."""

    kind: str  # "shift", "unload", "swing", "lift", "lower", "rest", "stance", "centre"
    duration_s: float
    body: object  # Quintic or CogShiftTrajectory: (tau) -> (x, y, z, yaw) pos, rate, acc
    feet: dict[int, object]  # leg -> foot trajectory (swing feet and held feet)
    swing_legs: frozenset[int]
    held: frozenset[int]
    gait: Gait  # the gait this step belongs to
    swing_leg: int | None = None
    message: str | None = None


@dataclass
class _Carrying:
    gait: Gait
    payload: Payload
    held_in_body_m: dict[int, Array]
    table: PhaseTable
    table_index: int = 0
    shifted: bool = False  # the COG has been moved for the next swing
    unloaded: bool = False  # ... and the next swing leg unloaded


class CarryPlanner:
    """The carrying gaits' state: what is held, the crawl's position in its table, the current shift.

    ``propose`` plans the next segment without changing state; ``commit`` takes it.
    """

    def __init__(self, geom: RobotGeometry, config: CarryConfig | None = None) -> None:
        self.geom = geom
        self.config = config or CarryConfig()
        self.reset()

    def reset(self) -> None:
        self._carrying: _Carrying | None = None
        self._lowered = None
        self._pending: _Carrying | None = None  # taking up: shifted, not yet lifted
        self._shift: tuple[float, CogShiftTrajectory] | None = None
        self._lowered: Gait | None = None  # put down: the body still has to centre over the feet

    @property
    def carrying(self) -> Gait | None:
        """The carrying gait whose load is up (or being taken up), else None."""
        state = self._carrying or self._pending
        return None if state is None else state.gait

    @property
    def payload(self) -> Payload | None:
        state = self._carrying or self._pending
        return None if state is None else state.payload

    @property
    def held_legs(self) -> frozenset[int]:
        return frozenset() if self._carrying is None else frozenset(self._carrying.held_in_body_m)

    def planned_cog(self, time_s: float) -> Array | None:
        """The planned COG ground projection (2,) during a COG shift, else None."""
        if self._shift is None:
            return None
        t0, shift = self._shift
        if not 0.0 <= time_s - t0 <= shift.duration_s:
            return None
        return shift.planned_cog(time_s - t0)

    def wants(self, gait: Gait) -> bool:
        """Whether the planner must hand this step to the carrying planner."""
        return gait in CARRY_GAITS or self.carrying is not None or self._lowered is not None

    def propose(
        self,
        *,
        time_s: float,
        body_pos: Array,
        body_vel: Array,
        feet_w_m: Array,
        gait: Gait,
        params: GaitParams,
        velocity_xy_mps: Array,
        ground_z_m: float,
        stretch: float = 1.0,
        stride_scale: float = 1.0,
    ) -> CarrySegment:
        """The next segment from rest-or-moving body state ``body_pos`` (x, y, z, yaw); ``stretch`` scales
        its duration, ``stride_scale`` (1 .. 0) shortens a swing's travel (to zero) or a crawl shift's COG
        margin (to half): the planner shortens what it cannot reach."""
        cfg = self.config
        feet = np.asarray(feet_w_m, dtype=float)
        body_pos = np.asarray(body_pos, dtype=float)
        if float(np.abs(body_vel).max()) > 1e-6:  # come to rest first (take-up after a walk)
            return self.rest(
                body_pos + 0.5 * np.asarray(body_vel) * 0.4,
                0.4,
                gait,
                kind="rest",
                from_vel=body_vel,
                from_pos=body_pos,
            )
        state = self._carrying
        if self._lowered is not None:  # put down: centre the body over the six feet
            end = body_pos.copy()
            end[:2] = feet[:, :2].mean(axis=0) - yaw_rotation(float(body_pos[3]))[
                :2, :2
            ] @ self.geom.nominal_feet_in_body[:, :2].mean(axis=0)
            duration = cfg.shift_period_s(self._lowered, float(np.hypot(*(end - body_pos)[:2]))) * stretch
            body = Quintic.rest_to_rest(body_pos, end, duration)
            return CarrySegment("centre", duration, body, {}, frozenset(), frozenset(), self._lowered)
        if state is None and self._pending is None:  # take up: step into the stance, shift the COG, then lift
            stance = self._stance_step(gait, body_pos, feet, params, ground_z_m, stretch)
            if stance is not None:
                return stance
            payload = payload_for(gait, cfg)
            target, c_lifted, held = take_up_target(
                self.geom, body_pos, feet, payload, cfg.hold_lift_m, cfg.take_up_margin_m
            )
            if target is None:
                return self.rest(body_pos, 0.2, gait, message="take-up impossible: support polygon too small")
            # the shift moves the COG of the standing robot; aim it so that the COG after the lift lands on target
            R0 = yaw_rotation(float(body_pos[3]))
            c_now = cog_with_payload(self.geom, body_pos[:3], R0, feet, payload)
            aim = target + (c_now[:2] - c_lifted[:2])
            shift = CogShiftTrajectory(
                self.geom,
                body_pos,
                feet,
                {},
                payload,
                aim,
                cfg.shift_period_s(gait, float(np.hypot(*(aim - c_now[:2])))) * stretch,
                cfg.cog_gain_per_s,
            )
            legs = ", ".join(str(leg + 1) for leg in payload.legs)
            return CarrySegment(
                "shift",
                shift.duration_s,
                shift,
                {},
                frozenset(),
                frozenset(),
                gait,
                message=f"taking up {payload.mass_kg:.1f} kg with legs {legs}: COG "
                f"{float(np.hypot(*(aim - c_now[:2]))):.3f} m toward the remaining supports",
            )
        if state is None:  # shifted: lift the held feet
            pending = self._pending
            assert pending is not None
            R0 = yaw_rotation(float(body_pos[3]))
            held = hold_pose(self.geom, body_pos[:3], R0, feet, pending.payload.legs, cfg.hold_lift_m)
            duration = cfg.lift_period_s * stretch
            moves = {
                leg: LandingTrajectory(feet[leg], np.zeros(3), body_pos[:3] + R0 @ r, duration)
                for leg, r in held.items()
            }
            return CarrySegment(
                "lift", duration, still_body(body_pos, duration), moves, frozenset(), frozenset(held), pending.gait
            )
        if gait != state.gait:  # put down where the feet are held
            duration = cfg.lift_period_s * stretch
            R0 = yaw_rotation(float(body_pos[3]))
            moves = {}
            for leg, r in state.held_in_body_m.items():
                start = body_pos[:3] + R0 @ r
                moves[leg] = LandingTrajectory(start, np.zeros(3), np.array([start[0], start[1], ground_z_m]), duration)
            legs = ", ".join(str(leg + 1) for leg in sorted(moves))
            return CarrySegment(
                "lower",
                duration,
                still_body(body_pos, duration),
                moves,
                frozenset(),
                frozenset(moves),
                state.gait,
                message=f"putting the load down: legs {legs} lowered",
            )
        return self._crawl(state, body_pos, feet, params, velocity_xy_mps, ground_z_m, stretch, stride_scale)

    def _held_feet(self, state: _Carrying, body: object, duration_s: float) -> dict[int, object]:
        return {leg: BodyFixedFoot(body, r, duration_s) for leg, r in state.held_in_body_m.items()}

    def rest(
        self,
        end: Array,
        duration: float,
        gait: Gait,
        *,
        kind: str = "rest",
        message: str | None = None,
        from_vel: Array | None = None,
        from_pos: Array | None = None,
    ) -> CarrySegment:
        start = end if from_pos is None else from_pos
        v0 = np.zeros(4) if from_vel is None else np.asarray(from_vel, dtype=float)
        body = Quintic.through(start, v0, np.zeros(4), end, np.zeros(4), np.zeros(4), duration)
        feet = {} if self._carrying is None else self._held_feet(self._carrying, body, duration)
        return CarrySegment(kind, duration, body, feet, frozenset(), frozenset(feet), gait, message=message)

    def _stance_step(
        self, gait: Gait, body_pos: Array, feet: Array, params: GaitParams, ground_z_m: float, stretch: float
    ) -> CarrySegment | None:
        """Before a take-up, with every foot still down: step the walking feet, one at a time and the body
        still, to the carrying stance (None when they stand there)."""
        R0 = yaw_rotation(float(body_pos[3]))
        offsets = self._stance_offsets(gait)
        table = phase_table(gait, self.config)
        for step in table.steps:
            leg = next(iter(step))
            target = np.array([*(body_pos[:2] + R0[:2, :2] @ offsets[leg, :2]), ground_z_m])
            if float(np.hypot(*(feet[leg, :2] - target[:2]))) > STANCE_TOLERANCE_M:
                duration = params.step_period_s * stretch
                swing = SwingTrajectory(feet[leg].copy(), target, params.step_height_m, duration)
                return CarrySegment(
                    "stance",
                    duration,
                    still_body(body_pos, duration),
                    {leg: swing},
                    frozenset({leg}),
                    frozenset(),
                    gait,
                    swing_leg=leg,
                    message=f"taking up: leg {leg + 1} steps into the {gait.value} stance",
                )
        return None

    def _stance_offsets(self, gait: Gait) -> Array:
        """Walking feet relative to the body in the carrying stance (6, 3), body frame."""
        offsets = self.geom.nominal_feet_in_body.copy()
        if gait is Gait.CARRY_TWO:
            offsets[[2, 5], 0] += self.config.two_middle_forward_m
            offsets[[3, 4], 0] += self.config.two_rear_forward_m
        return offsets

    def _crawl(
        self,
        state: _Carrying,
        body_pos: Array,
        feet: Array,
        params: GaitParams,
        velocity_xy: Array,
        ground_z_m: float,
        stretch: float,
        stride_scale: float,
    ) -> CarrySegment:
        cfg = self.config
        n_walk = len(state.table.walking_legs)
        pair_s = cfg.shift_period_s(state.gait) + cfg.unload_period_s * (cfg.unload_lift_m > 0.0) + params.step_period_s
        v = np.asarray(velocity_xy, dtype=float)
        stride = float(np.hypot(*v)) * n_walk * pair_s
        message = None
        if stride > params.stride_limit_m:
            v = v * params.stride_limit_m / stride
            message = f"carry speed limited to {float(np.hypot(*v)):.3f} m/s (stride {params.stride_limit_m:.2f} m)"
        R0 = yaw_rotation(float(body_pos[3]))
        offsets = self._stance_offsets(state.gait)
        # Reference pose: where the body stands over the walking feet in the carrying stance (their mean
        # less the stance offsets); stateless, so a shortened swing or a slipped foot corrects itself.
        walking = sorted(state.table.walking_legs)
        ref = (feet[walking, :2] - offsets[walking, :2] @ R0[:2, :2].T).mean(axis=0)
        at_stance = np.linalg.norm(feet[walking, :2] - (ref + offsets[walking, :2] @ R0[:2, :2].T), axis=1).max()
        if not v.any() and at_stance < 0.01 and not state.shifted:
            return self.rest(body_pos, 0.2, state.gait, message=message)
        leg = next(iter(state.table.steps[state.table_index]))
        supports = state.table.walking_legs - {leg}
        stance_s = (n_walk - 1) * pair_s

        def landing(ref_xy: Array) -> Array:  # under its stance offset at the middle of its coming stance
            return np.array([*(ref_xy + v * 0.5 * stance_s + R0[:2, :2] @ offsets[leg, :2]), ground_z_m])

        ref_next = ref + v * pair_s  # the feet stand still between a shift and its swing
        if not state.shifted:
            c_now = cog_with_payload(self.geom, body_pos[:3], R0, feet, state.payload)
            # The swing leg's own mass moves the COG as it travels: keep the margin at both ends of the swing.
            landed = feet.copy()
            landed[leg] = landing(ref_next)
            c_landed = cog_with_payload(self.geom, body_pos[:3], R0, landed, state.payload)
            # a shift the legs cannot reach is tried with less margin, down to half (stride_scale 1 .. 0)
            margin = cfg.cog_margin_m * (0.5 + 0.5 * stride_scale) + float(np.hypot(*(c_landed - c_now)[:2]))
            # the COG of a body over the reference pose (it keeps the body centred over its feet), brought
            # into the triangle: moving only as little as the margin needs lets the body wander to the edge
            # of its stance, where (measured) the crawl rocks onto two feet
            wanted = c_now[:2] + (ref_next - body_pos[:2])
            target = cog_target(feet[:, :2], frozenset(supports), wanted, margin)
            if target is None:
                return self.rest(body_pos, 0.2, state.gait, message=f"no room for the COG to lift leg {leg + 1}")
            shift = CogShiftTrajectory(
                self.geom,
                body_pos,
                feet,
                state.held_in_body_m,
                state.payload,
                target,
                cfg.shift_period_s(state.gait, float(np.hypot(*(target - c_now[:2])))) * stretch,
                cfg.cog_gain_per_s,
            )
            return CarrySegment(
                "shift",
                shift.duration_s,
                shift,
                self._held_feet(state, shift, shift.duration_s),
                frozenset(),
                frozenset(state.held_in_body_m),
                state.gait,
                swing_leg=leg,
                message=message,
            )
        if not state.unloaded and cfg.unload_lift_m > 0.0:
            duration = cfg.unload_period_s * stretch
            lifted = feet[leg] + [0.0, 0.0, cfg.unload_lift_m]
            unload = LandingTrajectory(feet[leg], np.zeros(3), lifted, duration)
            return self._leg_move("unload", state, body_pos, leg, unload)
        duration = params.step_period_s * stretch
        target = feet[leg] + stride_scale * (landing(ref_next) - feet[leg])
        swing = SwingTrajectory(feet[leg].copy(), target, params.step_height_m, duration)
        return self._leg_move("swing", state, body_pos, leg, swing, message)

    def _leg_move(
        self, kind: str, state: _Carrying, body_pos: Array, leg: int, foot: object, message: str | None = None
    ) -> CarrySegment:
        """A crawl segment in which only ``leg`` moves (``foot``, a trajectory with ``duration_s``): the body
        stands still and the held feet stay with it."""
        duration = float(foot.duration_s)  # type: ignore[attr-defined]
        body = still_body(body_pos, duration)
        moves = self._held_feet(state, body, duration)
        moves[leg] = foot
        held = frozenset(state.held_in_body_m)
        swinging = frozenset({leg})
        return CarrySegment(kind, duration, body, moves, swinging, held, state.gait, swing_leg=leg, message=message)

    def commit(self, segment: CarrySegment, time_s: float, body_end: Array, feet_w_m: Array) -> None:
        """Take a proposed segment: advance the take-up, the crawl or the put-down."""
        self._shift = (time_s, segment.body) if isinstance(segment.body, CogShiftTrajectory) else None
        cfg = self.config
        if segment.kind == "shift" and self._carrying is None:
            payload = payload_for(segment.gait, cfg)
            table = phase_table(segment.gait, cfg)
            self._pending = _Carrying(segment.gait, payload, {}, table)
        elif segment.kind == "lift":
            pending = self._pending
            assert pending is not None
            R0 = yaw_rotation(float(body_end[3]))
            held = {leg: (traj.end_w_m - body_end[:3]) @ R0 for leg, traj in segment.feet.items()}  # type: ignore[attr-defined]
            self._carrying = _Carrying(pending.gait, pending.payload, held, pending.table)
            self._pending = None
        elif segment.kind == "lower":
            self._carrying, self._lowered = None, segment.gait
        elif segment.kind == "centre":
            self._lowered = None
        elif segment.kind == "shift":
            state = self._carrying
            assert state is not None
            state.shifted = True
        elif segment.kind == "unload":
            state = self._carrying
            assert state is not None
            state.unloaded = True
        elif segment.kind == "swing":
            state = self._carrying
            assert state is not None
            state.shifted = state.unloaded = False
            state.table_index = (state.table_index + 1) % state.table.n_steps
