"""The controller: the paper's blocks called in diagram order once per 2 ms tick.

    sensors -> stability observer -> (adaptation) -> gait & trajectory planner
            -> (posture, compliance) -> joint motion calculator -> joint servo -> actuators

Posture and compliance run when a ``compliance_config`` is given (and enabled):
blind walking over rough terrain, with touch-down sensing in the planner.

``Controller.step(sensors, command) -> (ActuatorCommand, Telemetry)`` is a plain
call: tests and scenarios run it with no network and no browser.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from backend.control.adaptation import AdaptationConfig, Adapter
from backend.control.carry import CarryConfig, carry_refusal
from backend.control.cog_tracking import CogTracker, CogTrackingConfig
from backend.control.command import Command, validate_command  # the limits live there
from backend.control.compliance import ComplianceConfig, ComplianceController
from backend.control.gait_selector import GaitSelector, SelectorConfig
from backend.control.gaits import CARRY_GAITS, DEFAULT_PARAMS, Gait, LegPhase
from backend.control.joint_motion import JointMotionCalculator, JointTargets
from backend.control.mapped_ground import MappedGround
from backend.control.plan_ahead import PlanAhead, PlanAheadConfig
from backend.control.plan_worker import Runner, SyncRunner
from backend.control.planner import BodyVelocity, GaitPlanner, PlannedState, PlannerConfig, PlannerEvent
from backend.control.posture import PostureConfig, PostureController
from backend.control.servo import JointServo, ServoConfig
from backend.control.stability import ObserverConfig, StabilityEstimate, StabilityObserver
from backend.control.stability_kernels import compiled_hull, compiled_margin
from backend.control.stairs import StairProfile, StairsConfig, stairs_near, stairs_params
from backend.control.telemetry import Telemetry
from backend.frames import ActuatorCommand, PushRequest, SensorFrame
from backend.perception.metrics import TerrainMetrics, terrain_ahead
from robot_model.geometry import RobotGeometry
from robot_model.kernels import cog_world_of_feet, place_feet
from robot_model.kinematics import body_fk, nominal_feet_in_leg_frames
from robot_model.rotations import Array, mat_to_rpy, quat_to_mat, quat_to_rpy

GAIT_SELECTION_PERIOD_S = 0.25  # the auto gait looks at the terrain ahead this often
OBSERVER_WARMUP_S = 0.5  # after a reset the Kalman-filtered forces (and so the margin) start from zero
RELOCALISE_S = 0.5  # the known stairs and map are re-placed in the drifting planner frame this often


class Controller:
    """Planner -> joint motion -> servo, with the operator command applied once per tick."""

    def __init__(
        self,
        geom: RobotGeometry,
        *,
        control_dt_s: float = 0.002,
        planner_config: PlannerConfig | None = None,
        servo_config: ServoConfig | None = None,
        observer_config: ObserverConfig | None = None,
        adaptation_config: AdaptationConfig | None = None,
        compliance_config: ComplianceConfig | None = None,
        posture_config: PostureConfig | None = None,
        selector_config: SelectorConfig | None = None,
        carry_config: CarryConfig | None = None,
        cog_tracking_config: CogTrackingConfig | None = None,
        planner_runner: Runner | None = None,
        plan_ahead_config: PlanAheadConfig | None = None,
    ) -> None:
        """``compliance_config`` (None: off) switches on the foot impedances, touch-down sensing and
        the posture block (``posture_config``, its defaults when None); ``enabled=False`` keeps them off.
        ``planner_runner`` plans the steps ahead (backend.control.plan_worker): by default in-process in
        simulated time with no latency; the real-time backend passes a ``ProcessRunner``. :meth:`close`
        stops it."""
        self.geom = geom
        self.control_dt_s = control_dt_s
        self.observer = StabilityObserver(geom, observer_config, dt_s=control_dt_s)
        self.adapter = Adapter(geom.weight_n, adaptation_config)
        runner = planner_runner or SyncRunner()
        self.planner = PlanAhead(GaitPlanner(geom, planner_config, carry_config), runner, plan_ahead_config)
        self.joint_motion = JointMotionCalculator(geom)
        self.servo = JointServo.for_robot(geom, servo_config)
        self.compliance = ComplianceController(
            geom, compliance_config or ComplianceConfig(enabled=False), dt_s=control_dt_s
        )
        self.posture = PostureController(posture_config, dt_s=control_dt_s)
        self.cog_tracker = CogTracker(geom, cog_tracking_config, dt_s=control_dt_s)
        self._commanded: PlannedState | None = None  # the plan after posture and compliance
        self._offset: Array | None = None
        self._tick = 0
        self._t0 = 0.0
        self._last_command = Command()
        self._last_push: PushRequest | None = None
        self._velocity = BodyVelocity()
        self._gait = Gait.TRIPOD
        self._params = DEFAULT_PARAMS[Gait.TRIPOD]
        self._plan: PlannedState | None = None
        self.selector = GaitSelector(selector_config)
        self._auto_gait = False
        self._next_selection_s = 0.0
        self._terrain: TerrainMetrics | None = None
        self._targets: JointTargets | None = None
        self._held: JointTargets | None = None  # e-stop: the set-points frozen at the stop
        self._estimate: StabilityEstimate | None = None  # the last tick's, for the carrying gaits' take-up check
        self._body_rpy_rad = np.zeros(3)
        self._stairs_world: StairProfile | None = None  # the known stairs in the world frame
        self._foot_reach_m = float(np.abs(geom.nominal_feet_in_body[:, 0]).max())  # feet ahead of / behind the body
        self._next_relocalise_s = -math.inf

    def reset(self, sensors: SensorFrame) -> None:
        """Start from the measured state: body pose from the sensors, feet from the FK of the actuators."""
        R0 = quat_to_mat(sensors.body_quat_wxyz)
        feet = body_fk(
            self.geom, sensors.body_pos_w_m, R0, sensors.actuator_pos_m, nominal_feet_in_leg_frames(self.geom)
        )
        yaw = float(mat_to_rpy(R0)[2])
        self._t0, self._tick = sensors.time_s, 0
        self._last_command, self._last_push = Command(), None
        self._velocity, self._gait, self._params = BodyVelocity(), Gait.TRIPOD, DEFAULT_PARAMS[Gait.TRIPOD]
        self._auto_gait = False
        self._next_selection_s = sensors.time_s + OBSERVER_WARMUP_S
        self.selector.reset(Gait.TRIPOD, sensors.time_s)
        self.planner.request(self._velocity, self._gait, self._params)
        self.planner.reset(sensors.time_s, sensors.body_pos_w_m, yaw, feet)
        self._sensing = False
        self._sense_touch_down()
        self._plan = self._commanded = self.planner.update(sensors.time_s)
        self._targets, self._held = None, None
        self._estimate, self._body_rpy_rad = None, quat_to_rpy(sensors.body_quat_wxyz)
        self.compliance.reset()
        self.posture.reset()
        self.cog_tracker.reset()
        self._offset = None
        self.observer.reset()
        self.adapter.reset(sensors.time_s)
        self.servo.reset()
        self.joint_motion.reset()

    def close(self) -> None:
        """Stop the planner's runner (a worker process exits). The controller is not used after."""
        self.planner.close()

    @property
    def plan(self) -> PlannedState:
        """The planner's state at the last tick (what the joint motion calculator was given)."""
        if self._plan is None:
            raise RuntimeError("Controller.plan before reset")
        return self._plan

    def halt(self, reason: str) -> None:
        """Stop walking now (a lapsed deadman): swinging feet land within the touch-down time and the
        body comes to rest, instead of finishing the step at speed. Walking resumes with the next
        non-zero velocity command."""
        if self._plan is None:
            raise RuntimeError("Controller.halt before reset")
        self._velocity = BodyVelocity()
        self._last_command = replace(self._last_command, vx_mps=0.0, vy_mps=0.0, yaw_rate_rad_s=0.0)
        self.planner.request(self._velocity, self._gait, self._params)
        self.planner.touch_down(self.time_s, reason, halt=True)

    def estop(self) -> None:
        """Emergency stop: hold the actuators at their current set-points (zero rate) until :meth:`reset`.

        The planner and the adapter stop; the servo and the observer keep running.
        """
        if self._plan is None:
            raise RuntimeError("Controller.estop before reset")
        if self._held is None:
            targets = self._targets or self.joint_motion.update(self._plan)
            self._held = JointTargets(targets.q_ref_m, np.zeros_like(targets.qd_ref_mps), False)

    @property
    def estopped(self) -> bool:
        return self._held is not None

    @property
    def time_s(self) -> float:
        return self._t0 + self._tick * self.control_dt_s

    def step(self, sensors: SensorFrame, command: Command) -> tuple[ActuatorCommand, Telemetry]:
        if self._plan is None:
            raise RuntimeError("Controller.step before reset")
        events, push = self._apply_command(command)
        self._tick += 1
        t = self.time_s
        assert self._commanded is not None
        self._body_rpy_rad = quat_to_rpy(sensors.imu_quat_wxyz)  # the IMU's, once per tick
        # the feet's F/T sensors measure the ground only (a held object's grip sits above them): a held foot
        # that still stands, as it does early in a take-up lift, supports
        estimate = self.observer.update(sensors.foot_force_w_n[:, 2], self._measured_feet(sensors, self._commanded))
        if self._held is None:
            events += self._select_gait(t, estimate, sensors)
            events += self._adapt(t, estimate, sensors)
            self._relocalise(t, sensors)
            self._sense_touch_down()
            self._plan = self.planner.update(t, estimate.contact)
            self._commanded = self._track_cog(t, self._comply(t, self._plan, sensors, estimate), sensors)
            self._targets = self.joint_motion.update(self._commanded)
        plan, targets = self._plan, self._held or self._targets
        assert targets is not None
        servo_out = self.servo.update(
            sensors.actuator_pos_m, sensors.actuator_vel_mps, targets.q_ref_m, targets.qd_ref_mps
        )
        events += self.planner.drain_events()
        self._estimate = estimate
        if targets.clipped:
            events.append(PlannerEvent(t, "clipped", "a set-point was clipped to the stroke"))
        telemetry = Telemetry(
            time_s=t,
            gait=plan.gait,
            command=plan.command,
            body_pos_w_m=sensors.body_pos_w_m,
            body_rpy_rad=quat_to_rpy(sensors.body_quat_wxyz),
            planned_body_pos_w_m=plan.body_pos_w_m,
            planned_body_yaw_rad=plan.body_yaw_rad,
            leg_phase=plan.phases,
            contact=estimate.contact,
            foot_force_z_n=sensors.foot_force_w_n[:, 2],
            q_ref_m=targets.q_ref_m,
            qd_ref_mps=targets.qd_ref_mps,
            tracking_error_m=servo_out.tracking_error_m,
            servo_saturated=int(np.count_nonzero(servo_out.saturated)),
            step_index=plan.step_index,
            stability=estimate,
            zmp_multibody_w_m=sensors.zmp_multibody_w_m,
            adapting=self.adapter.active,
            operator_gait=self._gait,
            events=tuple(events),
            estopped=self._held is not None,
            compliance_offset_w_m=self._offset,
            auto_gait=self._auto_gait,
        )
        return ActuatorCommand(servo_out.force_n, push=push), telemetry

    def set_stairs(self, profile: StairProfile | None, config: StairsConfig | None = None) -> None:
        """The stairs ahead (world frame), for the stairs gait: from the map
        (``backend.control.stairs.profile_from_map``) or given dimensions. The planner's frame drifts
        from the world as the feet creep (~8 cm over a 4-step climb and the landing, measured), so the
        stairs are re-placed in it every RELOCALISE_S from the measured body pose (what LIDAR
        localisation against the map would give a real robot)."""
        self._stairs_world = profile
        self._next_relocalise_s = -math.inf
        self.planner.set_stairs(profile, config)

    def _relocalise(self, t: float, sensors: SensorFrame) -> None:
        """Express the known stairs and the terrain map in the planner's frame: shifted by the
        planned-minus-measured body xy."""
        known = self._stairs_world is not None or self._terrain is not None
        if not known or t < self._next_relocalise_s or self._plan is None:
            return
        self._next_relocalise_s = t + RELOCALISE_S
        drift = self._plan.body_pos_w_m[:2] - np.asarray(sensors.body_pos_w_m, dtype=float)[:2]
        self.planner.shift_ground_map(drift)
        if self._stairs_world is not None:
            origin = np.asarray(self._stairs_world.origin_xy_m) + drift
            self.planner.set_stairs(replace(self._stairs_world, origin_xy_m=(float(origin[0]), float(origin[1]))))

    @property
    def on_stairs(self) -> bool:
        """The robot stands on stairs (feet on treads of different heights, or the body pitched): a
        carrying gait must be refused now (see ``GaitPlanner.on_stairs``)."""
        return self.planner.on_stairs

    def set_terrain(self, metrics: TerrainMetrics | None) -> None:
        """The terrain the robot knows (its map's metrics, world frame): for the rolling gait choice, and
        for the swings, which land on the map's heights and clear what it shows on their way (with
        touch-down sensing; backend.control.mapped_ground)."""
        self._terrain = metrics
        ground = None if metrics is None else MappedGround.of(metrics.elevation, self.geom.leg.foot_radius_m)
        self.planner.set_ground_map(ground)
        self._next_relocalise_s = -math.inf

    def _sense_touch_down(self) -> None:
        """Touch-down sensing with compliance, except on the stairs gait: it places its feet on the treads
        it knows and trusts the plan (no seeking below a tread, no levelling against its pitch)."""
        sensing = self.compliance.enabled and self._gait is not Gait.STAIRS
        if sensing != self._sensing:
            self._sensing = sensing
            self.planner.sense_touch_down(self.compliance.config.landing_depth_m if sensing else None)
            self.planner.move_supports(self.compliance.load_offset_z_m)  # the feet stay where they stand
            self.compliance.reset()
            self.posture.reset()

    def _select_gait(self, t: float, estimate: StabilityEstimate, sensors: SensorFrame) -> list[PlannerEvent]:
        """Rolling gait selection (``auto``): the stairs gait near known stairs, elsewhere the gait from the
        terrain ahead and the predicted margin."""
        if not self._auto_gait or t < self._next_selection_s or self.carrying:
            return []
        self._next_selection_s = t + GAIT_SELECTION_PERIOD_S
        ahead = None
        if self._terrain is not None:
            yaw = float(quat_to_rpy(sensors.body_quat_wxyz)[2])
            ahead = terrain_ahead(self._terrain, (float(sensors.body_pos_w_m[0]), float(sensors.body_pos_w_m[1]), yaw))
        stairs = self._stairs_world
        if stairs is not None and stairs_near(stairs, sensors.body_pos_w_m, self._foot_reach_m):
            if self._gait is Gait.STAIRS:
                return []
            previous, rise = self._gait, float(np.abs(stairs.rise_m).max())
            self._gait, self._params = Gait.STAIRS, stairs_params(rise, stairs.min_run_m)
            reason = f"{len(stairs.rise_m)} risers ahead (rise {rise:.2f} m, run {stairs.min_run_m:.2f} m)"
            return [PlannerEvent(t, "gait", f"auto: {previous.value} -> stairs: {reason}")]
        if self._gait is Gait.STAIRS:  # past the stairs: the terrain ahead decides again, from the tripod up
            self.selector.reset(Gait.TRIPOD)
            gait, change = self.selector.update(t, ahead, estimate.margin_predicted)
            self._gait, self._params = gait, DEFAULT_PARAMS[gait]
            reason = "stairs behind" if change is None else f"stairs behind; {change.rsplit(': ', 1)[-1]}"
            return [PlannerEvent(t, "gait", f"auto: stairs -> {gait.value}: {reason}")]
        gait, reason = self.selector.update(t, ahead, estimate.margin_predicted)
        if reason is None:
            return []
        self._gait, self._params = gait, DEFAULT_PARAMS[gait]
        return [PlannerEvent(t, "gait", reason)]

    def _adapt(self, t: float, estimate: StabilityEstimate, sensors: SensorFrame) -> list[PlannerEvent]:
        """Rolling planning: let the adapter amend the operator's request before the planner runs.

        Not while carrying: the carrying gaits plan the COG into the support polygon (their margin is
        planned), and no other gait may put the held legs down. Not on the stairs gait either: it plans
        its footholds on the treads, and an interrupted swing or another gait would put feet on nosings."""
        assert self._plan is not None
        if self.carrying or self._gait is Gait.STAIRS:
            self.planner.hold_swings(False)
            self.planner.request(self._velocity, self._gait, self._params)
            return []
        planned = 1.0
        if estimate.margin_predicted < self.adapter.config.margin_threshold:
            planned = self.planned_margin(sensors, estimate)
        any_swing = LegPhase.SWING in self._plan.phases
        adaptation = self.adapter.update(t, estimate, self._gait, self._params, any_swing, planned)
        events = [] if adaptation.message is None else [PlannerEvent(t, "adapt", adaptation.message)]
        if adaptation.touch_down:
            cfg = self.adapter.config
            step_out = None
            if adaptation.step_out and estimate.zmp_predicted_w_m is not None:  # where the ZMP is heading
                shift = estimate.zmp_predicted_w_m - sensors.body_pos_w_m[:2]
                if np.hypot(*shift) > 1e-6:
                    step_out = cfg.step_out_m * shift / np.hypot(*shift)
            reason = f"predicted margin {estimate.margin_predicted:.2f}"
            self.planner.touch_down(t, reason, None, step_out)
        self.planner.hold_swings(adaptation.hold_swings)
        self.planner.request(self._velocity, adaptation.gait, adaptation.params)
        return events

    def planned_margin(self, sensors: SensorFrame, estimate: StabilityEstimate) -> float:
        """Eq (25) for the planned COG over the planned support: the margin the plan expects. The COG and
        the stance feet are placed, like the observer's feet (:meth:`_measured_feet`), relative to the
        measured body; 1 (unknown) with fewer than three stance feet. (Over the observer's polygon of the
        feet in contact instead, two rear feet that hung clear of the bricks took the planned margin down
        with the observed one, and a front foot lifted over the three left: bricks.laz started 2 cm to the
        side fell at 2.2 m.)"""
        plan = self._commanded
        assert plan is not None
        stance = [leg for leg, phase in enumerate(plan.phases) if phase is LegPhase.STANCE]
        hull = compiled_hull(self._measured_feet(sensors, plan)[stance, :2])
        if len(hull) < 3:
            return 1.0
        cog = cog_world_of_feet(self.geom, plan.body_pos_w_m, plan.body_rot_w, plan.feet_w_m)
        relative = (cog - plan.body_pos_w_m) @ plan.body_rot_w
        cog_xy = (sensors.body_pos_w_m + relative @ quat_to_mat(sensors.body_quat_wxyz).T)[:2]
        return compiled_margin(cog_xy, hull, estimate.reference_margin_m)

    def _comply(self, t: float, plan: PlannedState, sensors: SensorFrame, estimate: StabilityEstimate) -> PlannedState:
        """Posture (body level, at its height above the footholds), then eqs (18)-(20) on the feet;
        feet that touched down are handed to the planner (they support from the next tick)."""
        if not self._sensing:
            return plan
        leveled = self.posture.update(plan, self._body_rpy_rad)
        # touched-down feet by leg odometry when walking blind, at the commanded pose on a map; the stance
        # load limit only when walking blind (compliance.py)
        blind = self.planner.blind
        rpy = self._body_rpy_rad if blind else None
        forces = sensors.foot_force_w_n
        out = self.compliance.update(leveled, forces, estimate.contact, sensors.actuator_pos_m, rpy, limit_loads=blind)
        for leg, foot in out.touch_downs.items():
            self.planner.land(t, leg, foot)
        self._offset = out.offset_w_m
        return out.plan

    def _track_cog(self, t: float, plan: PlannedState, sensors: SensorFrame) -> PlannedState:
        """Carrying with two legs: the body moved so that the COG the encoders see follows the planned one
        (backend.control.cog_tracking); otherwise the plan (once the offset has decayed). Carrying with one
        leg needs no tracking: its five-leg polygons are wide, and tracking its short shifts lowered the
        margin at the lifts from 0.13 to 0.05 (measured over 2 m)."""
        carry = self.planner.carry
        payload = carry.payload if carry.carrying is Gait.CARRY_TWO else None
        if payload is None and not self.cog_tracker.active:
            return plan
        rpy = self._body_rpy_rad[:2]
        return self.cog_tracker.update(plan, sensors.actuator_pos_m, rpy, payload, carry.planned_cog(t))

    @property
    def carrying(self) -> bool:
        """A carrying gait is asked for, or its load is still up."""
        return self._gait in CARRY_GAITS or self.planner.carry.carrying is not None

    def carry_refusal(self, gait: Gait) -> str | None:
        """Why switching to ``gait`` must be refused now (carrying gaits: backend.control.carry), or None."""
        if gait not in CARRY_GAITS or self._plan is None:
            return None
        plan = self._plan
        trusted = self._estimate is not None and self.time_s >= self._t0 + OBSERVER_WARMUP_S
        return carry_refusal(
            self.geom,
            gait,
            current_gait=self.planner.carry.carrying or self._gait,
            body_pos_w_m=plan.body_pos_w_m,
            body_yaw_rad=plan.body_yaw_rad,
            body_speed_mps=float(np.linalg.norm(plan.body_vel_w_mps)),
            swinging=LegPhase.SWING in plan.phases,
            body_rpy_rad=self._body_rpy_rad,
            feet_w_m=self.planner.footholds_w_m,
            margin=self._estimate.margin if trusted and self._estimate is not None else None,
            config=self.planner.carry.config,
            stroke_margin_m=self.planner.config.stroke_margin_m,
            on_stairs=self.on_stairs,
        )

    @staticmethod
    def _measured_feet(sensors: SensorFrame, plan: PlannedState) -> Array:
        """Feet in the world as the robot senses them: the planned feet relative to the planned body
        (the legs track them to ~1 mm), placed at the measured body pose. The planner's own frame
        drifts from the world as the ball feet roll; the ZMP and the polygon must share the world's."""
        feet = np.empty((len(plan.feet_w_m), 3))
        body_pos, body_quat = sensors.body_pos_w_m, sensors.body_quat_wxyz
        place_feet(body_pos, body_quat, plan.feet_w_m, plan.body_pos_w_m, plan.body_rot_w, feet)
        return feet

    def _apply_command(self, command: Command) -> tuple[list[PlannerEvent], PushRequest | None]:
        """Validate a changed command; a refusal keeps the last good one. Returns events and a new push."""
        if command == self._last_command and command.push is self._last_push:
            return [], None
        reason = validate_command(command, self.geom)
        fired = self._last_push
        self._last_command, self._last_push = command, command.push  # a repeated bad command reports once
        if reason is not None:
            return [PlannerEvent(self.time_s, "refused", f"command refused: {reason}")], None
        self._velocity = BodyVelocity(float(command.vx_mps), float(command.vy_mps), float(command.yaw_rate_rad_s))
        new_push = command.push if command.push is not fired else None  # another field changed: no second push
        if command.auto_gait != self._auto_gait:
            self._auto_gait = command.auto_gait
            self._next_selection_s = max(self._next_selection_s, self.time_s)
            self.selector.reset(self._gait, self.time_s)
        if command.auto_gait:
            return [], new_push
        if command.gait is not None and command.gait != self._gait:
            refusal = self.carry_refusal(command.gait)
            if refusal is not None:
                return [PlannerEvent(self.time_s, "refused", f"gait {command.gait.value} refused: {refusal}")], new_push
            self._gait = command.gait
            self._params = command.params or DEFAULT_PARAMS[command.gait]
        elif command.params is not None:
            self._params = command.params
        return [], new_push
