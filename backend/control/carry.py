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

from dataclasses import dataclass

import numpy as np

from backend.control.carry_config import (
    STANCE_TOLERANCE_M,
    CarryConfig,
    payload_for,
    phase_table,
)
from backend.control.carry_model import (
    Payload,
    closest_point_in,
    cog_jacobian_with_payload,
    cog_target,
    cog_with_payload,
    shrunk_polygon,
)
from backend.control.carry_motion import (
    BodyFixedFoot,
    CogShiftTrajectory,
    carry_refusal,
    hold_pose,
    still_body,
    take_up_target,
)
from backend.control.feasibility import yaw_rotation
from backend.control.gaits import CARRY_GAITS, Gait, GaitParams, PhaseTable
from backend.control.trajectory import LandingTrajectory, Quintic, SwingTrajectory
from robot_model.geometry import RobotGeometry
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
