"""Gait and trajectory planner: rolling planning of body motion and footholds, one step at a time.

Time is cut into steps (one swing each). At every step boundary the planner
re-plans from the current planned state: it takes the newest operator command
and gait, limits the command to what the gait can do (stride limit), places
the swing feet so that each lands where it will sit under its hip at the
middle of its coming stance, and plans the body with a quintic that starts
from the current position, velocity and acceleration (so nothing jumps).
Before committing, it samples the whole step and checks every foot against
the leg workspace with a margin and every actuator rate against the screw
speed: it stretches the step a little when the screws are too slow, and
shortens the stride (bisection on the command) when a foot would leave the
workspace. A planned point outside the workspace is never commanded.

Touch-down sensing (on when the compliance block asks for it, see
:meth:`GaitPlanner.sense_touch_down`): swings reach ``landing_depth_m`` below
the expected ground, so a foot meets flat ground before its swing ends. A
swing foot that touches down while lowering (:meth:`GaitPlanner.land`) stops
where it is and is a support from then on, at its actual position, while the
other swing feet finish (early touch-down: ground higher than planned). A
swing that ends without contact is rolled on downward in a seek step until
the foot touches or the workspace ends (late touch-down: ground lower than
planned); the body comes to rest meanwhile.

World frame = the controller's odometry frame, initialised from the measured
body pose at reset; the ground is flat at z = 0 until terrain lands.

Layout: the step value and constants are in backend.control.step; this module
keeps the planner's state and the walking step; foothold queries
(footholds), step checks (step_checks), the recovery ladder (recovery),
touch-down handling (touchdown), stairs and carrying steps (stairs_steps,
carry_steps) and gait transitions (gait_transition) are functions of the
planner that take and return steps. ``update`` plans at a step boundary when
called; the controller's tick never calls it: backend.control.plan_ahead runs
it ahead, on a replica (backend.control.plan_worker).
"""

from __future__ import annotations

import math

import numpy as np

from backend.control import (
    carry_steps,
    closing,
    footholds,
    gait_transition,
    recovery,
    stairs_steps,
    step_checks,
    touchdown,
)
from backend.control.carry import CarryConfig, CarryPlanner
from backend.control.feasibility import sample_motion, yaw_rotation
from backend.control.gaits import DEFAULT_PARAMS, PHASE_TABLES, Gait, GaitParams, LegPhase
from backend.control.local_ground import GroundPlane
from backend.control.mapped_ground import MappedGround
from backend.control.stairs import (
    StairProfile,
    StairsConfig,
    nominal_cog_in_body,
    on_stairs,
)
from backend.control.step import (
    HOLD_STEP_S,
    BodyVelocity,
    PlannedState,
    PlannerConfig,
    PlannerEvent,
    Request,
    Step,
    advance_pose,
)
from backend.control.trajectory import HoldTrajectory, Quintic, SwingTrajectory, Trajectory
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.rotations import Array, rot_y


class GaitPlanner:
    """Rolling step planner (see module docstring). ``update(t)`` once per control tick."""

    def __init__(
        self, geom: RobotGeometry, config: PlannerConfig | None = None, carry_config: CarryConfig | None = None
    ) -> None:
        self.geom = geom
        self.config = config or PlannerConfig()
        self.carry = CarryPlanner(geom, carry_config)  # the carrying gaits' steps (backend.control.carry)
        self._nominal_xy = geom.nominal_feet_in_body[:, :2]
        self._ground_z = geom.leg.foot_radius_m
        self._events: list[PlannerEvent] = []
        self._last_message: dict[str, str] = {}
        self._request = Request()
        self._feet_w = np.zeros((N_LEGS, 3))
        self._last_swing = np.full(N_LEGS, -1)
        self._table_index = 0
        self._step: Step | None = None
        self._hold_swings = False
        self._landing_depth_m: float | None = None  # None: no touch-down sensing (the plan is trusted)
        self._map: MappedGround | None = None  # the terrain map footholds are planned on (sensing only)
        self._map_calibrated = False
        self._plane: GroundPlane | None = None  # the footholds' plane, cached by _ground_plane
        self._plane_key = b""
        self._contact: tuple[bool, ...] | None = None
        self._ungrounded: set[int] = set()  # feet that sought and found no ground, until they touch or swing
        self._closed: set[int] = set()  # legs that took their closing step since the robot stopped
        self._transition: list[int] = []  # after a gait change: the new gait's steps still to take, in order
        self._tidying = False  # onto the stairs gait: feet far from its places step there alone first
        self._made_room = False  # a room step moved the body, and no foot has stepped since
        self._raised: tuple[frozenset[int], GaitParams] | None = None  # a raise step's swing legs, next at its height
        self._stairs: StairProfile | None = None
        self._stairs_config = StairsConfig()
        self._cog_body = nominal_cog_in_body(geom)
        self._stairs_down = False  # the stairs gait's current cycle goes down (DESCENT_STEPS)

    # --- stairs (Gait.STAIRS, see backend.control.stairs) ---------------------------------
    def set_stairs(self, profile: StairProfile | None, config: StairsConfig | None = None) -> None:
        """The stairs ahead (planner frame), or None: the stairs gait then plans for flat ground."""
        self._stairs = profile
        self._stairs_config = config or self._stairs_config

    @property
    def on_stairs(self) -> bool:
        """Feet on treads of different heights or the body pitched: gaits that need level ground
        (carrying) must not start now."""
        return on_stairs(self.footholds_w_m, self.body_pitch_rad)

    @property
    def body_pitch_rad(self) -> float:
        """The planned body pitch at the end of the current step [rad] (0 when level)."""
        return 0.0 if self._step is None else stairs_steps.pitch_end(self._step)[0]

    def sense_touch_down(self, landing_depth_m: float | None) -> None:
        """Switch touch-down sensing on (swings reach ``landing_depth_m`` below the expected ground,
        late feet seek the ground) or off (None: swings end on the expected ground, contact is ignored)."""
        if landing_depth_m is not None and not (math.isfinite(landing_depth_m) and 0.0 <= landing_depth_m <= 0.05):
            raise ValueError(f"landing depth must be in [0, 0.05] m, got {landing_depth_m!r}")
        self._landing_depth_m = landing_depth_m

    def swing_plan(self, leg: int) -> tuple[float, Trajectory] | None:
        """(start time, trajectory as planned) of the leg's swing in the current step, or None."""
        if self._step is None or leg not in self._step.planned:
            return None
        return self._step.t_start_s, self._step.planned[leg]

    # --- the expected ground (flat, the map, or the plane through the footholds) -----------
    def set_ground_map(self, ground: MappedGround | None) -> None:
        """The terrain map the swings plan on (with touch-down sensing), or None: walk blind."""
        self._map = ground
        self._map_calibrated = ground is not None and ground.calibrate(self.footholds_w_m)

    def shift_ground_map(self, shift_xy_m: Array) -> None:
        """The planner frame's x-y drift from the map's (planner minus world)."""
        if self._map is not None:
            self._map.shift_xy_m = np.asarray(shift_xy_m, dtype=float)[:2].copy()

    @property
    def blind(self) -> bool:
        """No terrain map is set: the swings expect the flat ground at z = 0 of the planner's frame."""
        return self._map is None

    @property
    def _mapped(self) -> bool:
        return self._map is not None and self._map_calibrated

    @property
    def footholds_w_m(self) -> Array:
        """Where each foot stands or last stood (6, 3): touched-down feet at their actual position."""
        feet = self._feet_w.copy()
        if self._step is not None:
            for leg, swing in self._step.swings.items():
                if isinstance(swing, HoldTrajectory):
                    feet[leg] = swing.end_w_m
        return feet

    # --- touch-down (backend.control.touchdown) ---------------------------------------------
    def land(self, time_s: float, leg: int, foot_w_m: Array) -> bool:
        """A swing foot touched down at ``foot_w_m``: :func:`backend.control.touchdown.land`."""
        return touchdown.land(self, time_s, leg, foot_w_m)

    def touch_down(
        self,
        time_s: float,
        reason: str,
        body_height_m: float | None = None,
        step_out_w_m: Array | None = None,
        *,
        halt: bool = False,
    ) -> bool:
        """Interrupt the current step now: :func:`backend.control.touchdown.touch_down`."""
        return touchdown.touch_down(self, time_s, reason, body_height_m, step_out_w_m, halt=halt)

    def move_supports(self, dz_w_m: Array) -> None:
        """Move the supports' footholds in z: :func:`backend.control.touchdown.move_supports`."""
        touchdown.move_supports(self, dz_w_m)

    def hold_at_boundary(self, contact: tuple[bool, ...] | None, duration_s: float = HOLD_STEP_S) -> None:
        """Finish the step and hold the stance: :func:`backend.control.touchdown.hold_at_boundary`."""
        touchdown.hold_at_boundary(self, contact, duration_s)

    # --- operator side -------------------------------------------------------------
    def request(self, command: BodyVelocity, gait: Gait | None = None, params: GaitParams | None = None) -> None:
        """New command, gait and/or parameters: they take effect at the next step boundary.

        Without ``params`` a gait change brings that gait's defaults, and the same gait keeps its parameters.
        """
        new_gait = gait or self._request.gait
        if params is None:
            params = self._request.params if new_gait == self._request.gait else DEFAULT_PARAMS[new_gait]
        self._request = Request(command, new_gait, params)

    def hold_swings(self, hold: bool) -> None:
        """While set, no new swing starts: every new step keeps all feet down (stability first)."""
        self._hold_swings = hold

    @property
    def gait(self) -> Gait:
        return self._step.gait if self._step else self._request.gait

    def _emit(self, time_s: float, kind: str, message: str) -> None:
        """Queue an event, skipping a repeat of the last message of its kind (steady limits report once)."""
        if self._last_message.get(kind) != message:
            self._last_message[kind] = message
            self._events.append(PlannerEvent(time_s, kind, message))

    def drain_events(self) -> list[PlannerEvent]:
        events, self._events = self._events, []
        return events

    # --- loop side -------------------------------------------------------------------
    def reset(self, time_s: float, body_pos_w_m: Array, body_yaw_rad: float, feet_w_m: Array) -> None:
        """Start from rest at the given body pose with the feet where they are."""
        self._feet_w = np.array(feet_w_m, dtype=float)
        self._last_swing[:] = -1
        self._table_index = 0
        self.carry.reset()
        self._closed.clear()
        self._ungrounded.clear()
        self._transition.clear()
        self._tidying = self._made_room = False
        self._raised = None
        x0 = np.array([*body_pos_w_m, body_yaw_rad], dtype=float)
        zero = np.zeros(4)
        body = Quintic.through(x0, zero, zero, x0, zero, zero, HOLD_STEP_S)
        req = self._request
        self._step = Step(0, time_s, HOLD_STEP_S, req.gait, req.params, frozenset(), body, {}, BodyVelocity())

    def update(self, time_s: float, contact: tuple[bool, ...] | None = None) -> PlannedState:
        """The plan at ``time_s``; re-plans first when a step boundary has been reached.

        ``contact`` (per foot, from the stability observer) is used with touch-down sensing: a swing
        that ends without contact is rolled on downward (a seek step) instead of becoming a support.
        """
        if self._step is None:
            raise RuntimeError("GaitPlanner.update before reset")
        self._contact = contact
        while time_s >= self._step.t_end_s - 1e-9:
            late, lost = touchdown.finish_step(self, self._step)
            if self._map is not None:  # the map's height against the footholds, as they now stand
                self._map_calibrated = self._map.calibrate(self.footholds_w_m)
            self._step = (
                touchdown.seek_step(self, self._step, late, lost) if late or lost else self._plan_step(self._step)
            )
            if self._step.swings:
                self._made_room = False  # a foot moved: the room step has been used
        return self._evaluate(self._step, time_s)

    # --- planning ----------------------------------------------------------------------

    def _body_end_state(self, step: Step) -> tuple[Array, Array, Array]:
        return step.body(step.duration_s)

    def _nominal_places(self, body_xy: Array, yaw: float) -> Array:
        """The feet's nominal places (6, 2) under a body at ``body_xy`` with heading ``yaw``."""
        return body_xy + self._nominal_xy @ yaw_rotation(float(yaw))[:2, :2].T

    def _plan_step(self, prev: Step) -> Step:
        req = self._request
        t0, index = prev.t_end_s, prev.index + 1
        if self.carry.wants(req.gait):
            return carry_steps.carry_step(self, prev, index)
        gait, params = req.gait, req.params
        command = step_checks.limit_command(self, req.command, gait, params, t0)
        pos, vel, _ = self._body_end_state(prev)
        if req.gait != prev.gait:
            self._transition = gait_transition.transition_order(self, gait, params, pos[:2], command, float(pos[3]))
            self._emit(t0, "gait", f"gait {prev.gait.value} -> {req.gait.value}")
            self._tidying = stairs_steps.stairs_active(gait)
        if self._hold_swings:
            return self._hold_step(prev, index, gait, params)
        if self._tidying:
            # The stairs gait's cycle assumes its stance: a foot left 0.37 m behind by the approach stalled it
            # for 33 s ("leg 1 U2 cone", stairs.ply, docs/performance.md).
            tidy = recovery.mend_step(self, prev, index, gait, params, params.step_period_s)
            if tidy is not None:
                return tidy
            self._tidying = False
        stopped = command.is_zero and float(np.abs(vel).max()) < 1e-6
        if not command.is_zero:
            self._closed.clear()
        elif stopped:
            # Stopped: close the stance (feet to nominal) with one step per leg at most, then stand. With
            # touch-down sensing a foot stops where it meets the ground, so a closing step need not bring it
            # within the tolerance; stepping again would only repeat that. The body height settles (the
            # footholds moved) without a step.
            if not closing.off_nominal(self, pos[:2], pos[3]) - self._closed:
                settle = closing.settle_step(self, prev, index, gait, params)
                if settle is not None:
                    return settle
        raised, self._raised = self._raised, None
        if raised is not None and gait == prev.gait and not self._transition:
            # the step a raise step made room for, at the raised height; the cycle then goes on where it was
            return self._feasible_step(prev, index, gait, raised[1], raised[0], command)
        if self._transition:
            self._table_index = self._transition.pop(0)
        swing_legs = PHASE_TABLES[gait].steps[self._table_index]
        if stopped:  # a closing step: one foot at a time where the swing set would leave a narrow support
            swing_legs = closing.closing_legs(self, pos, swing_legs)
        step = self._feasible_step(prev, index, gait, params, swing_legs, command)
        self._table_index = (self._table_index + 1) % PHASE_TABLES[gait].n_steps
        if stopped:
            self._closed |= swing_legs
        return step

    def _hold_step(
        self,
        prev: Step,
        index: int,
        gait: Gait,
        params: GaitParams,
        duration_s: float = HOLD_STEP_S,
        height_m: float | None = None,
        shift_m: Array | None = None,
    ) -> Step:
        """No foot moves; the body comes to rest from its current state (a quintic stop covers v T / 2),
        at ``height_m`` when given, moved by ``shift_m`` (x, y, z) when given."""
        pos, vel, acc = self._body_end_state(prev)
        zero = np.zeros(4)
        end = pos + 0.5 * vel * duration_s
        if height_m is not None:
            end[2] = height_m
        if shift_m is not None:
            end[:3] += shift_m
        body = Quintic.through(pos, vel, acc, end, zero, zero, duration_s)
        pitch = stairs_steps.pitch_to(prev, None, duration_s)
        return Step(index, prev.t_end_s, duration_s, gait, params, frozenset(), body, {}, BodyVelocity(), pitch=pitch)

    def _make_step(
        self,
        prev: Step,
        index: int,
        gait: Gait,
        params: GaitParams,
        swing_legs: frozenset[int],
        command: BodyVelocity,
        duration_s: float,
        *,
        stairs: bool = True,
        reach: float = 1.0,
        apex: bool = False,
    ) -> Step:
        """A walking step; ``reach`` < 1 moves each swing foot only that fraction of the way to its foothold
        (a partial step that brings a foot left far behind closer when the whole way cannot be reached);
        ``apex``: on a map the swings lift to a fixed apex, not over their lines (:meth:`_swing_to`)."""
        if stairs and stairs_steps.stairs_active(gait):
            return stairs_steps.make_stairs_step(self, prev, index, params, swing_legs, command, duration_s)
        pos0, vel0, acc0 = self._body_end_state(prev)
        T = duration_s
        yaw_end = pos0[3] + 0.5 * (vel0[3] + command.yaw_rate_rad_s) * T
        c, s = math.cos(yaw_end), math.sin(yaw_end)
        v_end_xy = np.array([c * command.vx_mps - s * command.vy_mps, s * command.vx_mps + c * command.vy_mps])
        vel1 = np.array([v_end_xy[0], v_end_xy[1], 0.0, command.yaw_rate_rad_s])
        pos1 = pos0 + 0.5 * (vel0 + vel1) * T
        pos1[2] = footholds.body_z(self, params.body_height_m, pos1[:2])
        body = Quintic.through(pos0, vel0, acc0, pos1, vel1, np.zeros(4), T)
        stance_s = PHASE_TABLES[gait].stance_steps * params.step_period_s
        mid_xy, mid_yaw = advance_pose(pos1[:2], pos1[3], command, 0.5 * stance_s)
        rot_mid = yaw_rotation(float(mid_yaw))[:2, :2]
        swings = {}
        heading = np.array([math.cos(float(mid_yaw)), math.sin(float(mid_yaw))])
        for leg in swing_legs:
            start = self._feet_w[leg]
            target_xy = start[:2] + reach * (mid_xy + rot_mid @ self._nominal_xy[leg] - start[:2])
            swings[leg] = self._swing_to(leg, target_xy, heading, params, T, apex=apex)
        pitch = stairs_steps.pitch_to(
            prev, footholds.slope_pitch(self, float(pos1[3])), T
        )  # off the stairs: level, or a slope's
        return Step(index, prev.t_end_s, T, gait, params, swing_legs, body, swings, command, pitch=pitch)

    def _walk_step(
        self,
        prev: Step,
        index: int,
        gait: Gait,
        params: GaitParams,
        swing_legs: frozenset[int],
        command: BodyVelocity,
        duration_s: float,
        reach: float = 1.0,
        apex: bool = False,
    ) -> tuple[Step, str | None, float]:
        """A walking step and its ``step_checks.check_walk``. On a map the swings lift over their lines
        (``footholds.swing_over_line_m``), or with ``apex`` each to a fixed apex (``footholds.swing_apex_z``)."""
        step = self._make_step(prev, index, gait, params, swing_legs, command, duration_s, reach=reach, apex=apex)
        return (step, *step_checks.check_walk(self, step))

    def _feasible_step(
        self, prev: Step, index: int, gait: Gait, params: GaitParams, swing_legs: frozenset[int], command: BodyVelocity
    ) -> Step:
        T = params.step_period_s
        step, violation, speed_ratio = self._walk_step(prev, index, gait, params, swing_legs, command, T)
        if violation is None and speed_ratio <= 1.0:
            self._last_message.pop("stretch", None)
        if violation is None and speed_ratio > 1.0:
            stretch = min(speed_ratio, self.config.max_step_stretch)
            step, violation, speed_ratio = self._walk_step(prev, index, gait, params, swing_legs, command, T * stretch)
            self._emit(prev.t_end_s, "stretch", f"steps stretched x{stretch:.2f}: screws too slow")
        if violation is None and speed_ratio <= 1.0 + 1e-9:
            self._last_message.pop("stride", None)
            return step
        # Shorten the stride: bisect the command scale (0 = keep the body's momentum only).
        lo, hi, best = 0.0, 1.0, None
        for _ in range(7):
            k = 0.5 * (lo + hi)
            trial, bad, ratio = self._walk_step(
                prev, index, gait, params, swing_legs, command.scaled(k), step.duration_s
            )
            if bad is None and ratio <= 1.0 + 1e-9:
                lo, best = k, trial
            else:
                hi = k
        if best is None:
            return recovery.fallback_step(self, prev, index, gait, params, swing_legs, step.duration_s, violation)
        self._emit(prev.t_end_s, "stride", f"stride shortened to {lo:.0%}: {violation or 'screw speed'}")
        return best

    def _swing_to(
        self, leg: int, target_xy: Array, heading: Array, params: GaitParams, duration_s: float, apex: bool = False
    ) -> Trajectory:
        """A walking swing from where the foot stands to ``target_xy`` (moved off the map's holes along the
        heading, then off its edges) on the expected ground; with touch-down sensing it ends below it, to feel
        for it. With a map it lifts over its line (``footholds.swing_over_line_m``), or with ``apex`` to a fixed
        apex."""
        start = self._feet_w[leg].copy()
        target_xy = footholds.off_edges(self, footholds.off_holes(self, target_xy, heading))
        ground = footholds.expected_ground_z(self, target_xy)
        target = np.array([*target_xy, ground - (self._landing_depth_m or 0.0)])
        if self._landing_depth_m is None:
            return SwingTrajectory(start, target, params.step_height_m, duration_s)
        over_line = None if apex else footholds.swing_over_line_m(self, start, target, params.step_height_m)
        if over_line is not None:
            return SwingTrajectory(start, target, params.step_height_m, duration_s, over_line_m=over_line)
        apex_z = footholds.swing_apex_z(self, start, target_xy, ground, params.step_height_m)
        return SwingTrajectory(start, target, params.step_height_m, duration_s, apex_z_m=apex_z)

    # --- evaluation ---------------------------------------------------------------------
    def _evaluate(self, step: Step, time_s: float) -> PlannedState:
        tau = time_s - step.t_start_s
        pos, vel, feet, feet_vel = sample_motion(step.body, step.swings, self._feet_w, tau)
        swinging = [
            leg in step.swings and not isinstance(step.swings[leg], HoldTrajectory) and leg not in step.held
            for leg in range(N_LEGS)
        ]
        phases = tuple(
            LegPhase.HELD if leg in step.held else LegPhase.SWING if swinging[leg] else LegPhase.STANCE
            for leg in range(N_LEGS)
        )
        rot, angvel = yaw_rotation(float(pos[3])), np.array([0.0, 0.0, vel[3]])
        if step.pitch is not None:
            pitch, pitch_rate, _ = step.pitch(tau)
            angvel = angvel + rot @ np.array([0.0, float(pitch_rate[0]), 0.0])  # about the yawed body y
            rot = rot @ rot_y(float(pitch[0]))
        landing = tuple(
            swinging[leg] and (not isinstance(step.swings[leg], SwingTrajectory) or tau > 0.5 * step.duration_s)
            for leg in range(N_LEGS)
        )
        return PlannedState(
            time_s=time_s,
            body_pos_w_m=pos[:3],
            body_yaw_rad=float(pos[3]),
            body_rot_w=rot,
            body_vel_w_mps=vel[:3],
            body_angvel_w_rad_s=angvel,
            feet_w_m=feet,
            feet_vel_w_mps=feet_vel,
            phases=phases,
            gait=step.gait,
            step_index=step.index,
            step_fraction=min(1.0, tau / step.duration_s),
            command=step.command,
            landing=landing,
        )
