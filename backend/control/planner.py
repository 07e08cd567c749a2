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
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from backend.control.carry import CarryConfig, CarryPlanner
from backend.control.feasibility import check_motion, sample_motion, yaw_rotation
from backend.control.gaits import DEFAULT_PARAMS, PHASE_TABLES, Gait, GaitParams, LegPhase
from backend.control.local_ground import GroundPlane, fit_ground_plane
from backend.control.mapped_ground import MappedGround
from backend.control.stability import convex_hull, edge_distances
from backend.control.stairs import (
    FLAT,
    StairProfile,
    StairsConfig,
    aim_foot_xy,
    body_pose_on_stairs,
    descending,
    foothold_on_stairs,
    nominal_cog_in_body,
    on_stairs,
    swing_apex_m,
    swing_legs_for,
)
from backend.control.trajectory import HoldTrajectory, LandingTrajectory, Quintic, SwingTrajectory, Trajectory
from backend.params import tunable, validate
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.kinematics import feet_in_leg_frames
from robot_model.leg import LIMIT_NAMES, leg_ik, limit_margins
from robot_model.rotations import Array, rot_y

# A step that cannot reach its footholds even at zero stride tries to move its swing feet part of the way:
# on the ramp a front foot left 20 cm behind could not swing to its foothold, every one of its steps was
# skipped, and it fell 54 cm behind while the others walked on.
PARTIAL_REACHES = (0.6, 0.3)
MEND_MIN_M = 0.1  # a foot this far from its place under the body may step there alone
ROOM_MOVE_M = 0.03  # no foot can step: the body moves this far (per axis) to give a leg at a limit room
ROOM_NEEDED = 2.0  # ... when the stance's worst limit is within this many times its safety margin
RAISE_STEPS_M = (0.03, 0.06, 0.09)  # with a map, a swing too low to lift over its way: the body rises first
HOLD_STEP_S = 0.2  # standing still: re-check the command this often
TOUCH_DOWN_S = 0.25  # an interrupted swing lands this fast (6 cm at ~0.45 m/s peak foot speed)
EARLY_TOLERANCE_M = 0.005  # a touch-down this far above the planned foothold counts as early
SEEK_PEAK_SPEED_MPS = 0.08  # a late foot reaches down this fast at most (a rest-to-rest quintic)
MAX_SEEK_DEPTH_M = 0.15  # never reach further below the planned foothold (the leg's reach down ~0.165 m)
SEEK_DEPTHS_M = (MAX_SEEK_DEPTH_M, 0.10, 0.07, 0.04, 0.02)  # tried in turn: the deepest the workspace allows
# With touch-down sensing the ground is unknown: a swing clears ``step height`` above the expected ground
# (what may lie ahead) and lifts at least this much from where it stands (stepping down off a brick).
MIN_LIFT_M = 0.03
SUPPORT_MARGIN_M = 0.05  # a walking step keeps the body's projection this far inside its standing feet
LIFT_SUPPORT_MIN_M = 0.02  # and no foot lifts with it nearer than this to the edge of the feet left
MAX_BEHIND_M = 0.3  # with a map, a walking step leaves no standing foot further behind its place than this
HOLE_MARGIN_M = 0.03  # with a map: a foothold keeps this clear of a hole's edge (beyond the foot's radius)
MAX_FOOTHOLD_SHIFT_M = 0.3  # ... and is moved along the heading at most this far to find solid ground
FOOTHOLD_SEARCH_STEP_M = 0.02  # the map's cell
EDGE_STEP_M = 0.045  # with a map: a foothold straddling more than this is on an edge (the scans' own spread
# over 5 cm of flat floor is 2.5 cm at the median, 3.8 cm at the 90th percentile)
EDGE_MARGIN_M = 0.02  # ... within this of the foot (its landing's scatter)
MAX_EDGE_SHIFT_M = 0.08  # ... and is moved at most this far, nearest first, to even ground


def _offsets_nearest_first(radius_m: float, step_m: float) -> Array:
    """The grid points (n, 2) within ``radius_m`` of the origin, ``step_m`` apart, origin excluded, nearest first."""
    k = round(radius_m / step_m)
    i, j = np.mgrid[-k : k + 1, -k : k + 1].reshape(2, -1)
    d2 = i * i + j * j
    keep = (d2 > 0) & (d2 <= k * k)
    order = np.argsort(d2[keep], kind="stable")
    return step_m * np.column_stack([i[keep], j[keep]])[order].astype(float)


_EDGE_OFFSETS = _offsets_nearest_first(MAX_EDGE_SHIFT_M, FOOTHOLD_SEARCH_STEP_M)
SWING_CLEARANCE_M = 0.03  # with a map: a swing's apex clears the highest ground on its way by this
# A new gait's first swing leaves the body's projection at least this far inside the support polygon
# (a third of the tripod's nominal margin H = 0.27 m), when some step of the new gait allows it.
TRANSITION_MARGIN_M = 0.09
SETTLE_SPEED_MPS = 0.05  # standing, the body moves to a new height this fast at most (peak)
CARRY_RETRY_S = 1.0  # a carrying step that is not feasible is tried again after this (a COG shift costs ~0.2 s)
MAX_LOOKAHEAD_M = 0.3  # stairs: the body's height and pitch anticipate the treads half a run ahead, at most this


@dataclass(frozen=True)
class BodyVelocity:
    """Operator's velocity command in the body frame: forward, left [m/s], yaw rate [rad/s]."""

    vx_mps: float = 0.0
    vy_mps: float = 0.0
    yaw_rate_rad_s: float = 0.0

    def scaled(self, k: float) -> BodyVelocity:
        return BodyVelocity(self.vx_mps * k, self.vy_mps * k, self.yaw_rate_rad_s * k)

    @property
    def is_zero(self) -> bool:
        return self.vx_mps == 0.0 and self.vy_mps == 0.0 and self.yaw_rate_rad_s == 0.0


@dataclass(frozen=True, kw_only=True)
class PlannerConfig:
    """Safety margins and search settings of the planner."""

    stroke_margin_m: float = tunable(0.008, 0.0, 0.05, 0.001, "m")
    cone_margin_deg: float = tunable(3.0, 0.0, 10.0, 0.5, "deg")
    max_step_stretch: float = tunable(1.3, 1.0, 2.0, 0.05)
    # With touch-down sensing and a map the body pitches with a slope under the footholds (their plane, along
    # the heading) by what exceeds the deadband: rubble's random tilts stay level, and on the 12 deg ramp a
    # level body squeezed the front legs' strokes and stretched the rear ones until no stride fitted.
    slope_pitch_deadband_deg: float = tunable(6.0, 0.0, 20.0, 0.5, "deg")
    slope_pitch_gain: float = tunable(1.0, 0.0, 1.0, 0.05)
    samples_per_step: int = 13
    stand_tolerance_m: float = 0.01  # feet this close to nominal: no need to step when stopped

    def __post_init__(self) -> None:
        validate(self)
        if self.samples_per_step < 3:
            raise ValueError("samples_per_step must be at least 3")


@dataclass(frozen=True)
class PlannerEvent:
    time_s: float
    kind: str  # "gait", "clamped", "stride", "stretch"
    message: str


@dataclass(frozen=True)
class PlannedState:
    """What the planner wants at one instant: body pose and twist, feet and their velocities (world)."""

    time_s: float
    body_pos_w_m: Array  # (3,)
    body_yaw_rad: float
    body_rot_w: Array  # (3, 3)
    body_vel_w_mps: Array  # (3,)
    body_angvel_w_rad_s: Array  # (3,)
    feet_w_m: Array  # (6, 3) foot-sphere centres
    feet_vel_w_mps: Array  # (6, 3)
    phases: tuple[LegPhase, ...]
    gait: Gait
    step_index: int
    step_fraction: float
    command: BodyVelocity  # as applied to this step (limited)
    landing: tuple[bool, ...] = ()  # per leg: a swing foot on its way down (where a touch-down is expected)


def advance_pose(xy: Array, yaw: float, command: BodyVelocity, duration_s: float) -> tuple[Array, float]:
    """Body pose after ``duration_s`` of a constant body-frame twist (exact arc)."""
    w, t = command.yaw_rate_rad_s, duration_s
    v = np.array([command.vx_mps, command.vy_mps])
    if abs(w * t) < 1e-9:
        integral = np.eye(2) * t
    else:
        integral = np.array([[math.sin(w * t), -(1 - math.cos(w * t))], [1 - math.cos(w * t), math.sin(w * t)]]) / w
    c, s = math.cos(yaw), math.sin(yaw)
    return xy + np.array([[c, -s], [s, c]]) @ (integral @ v), yaw + w * t


@dataclass
class _Step:
    index: int
    t_start_s: float
    duration_s: float
    gait: Gait
    params: GaitParams
    swing_legs: frozenset[int]
    body: Quintic  # axes x, y, z, yaw
    swings: dict[int, Trajectory]  # a foot that touched down early holds (HoldTrajectory)
    command: BodyVelocity
    stepped_out: bool = False  # an interrupted swing already re-aimed into a push
    seeking: bool = False  # a seek step: late feet reach down for the ground
    planned: dict[int, Trajectory] = field(default_factory=dict)  # the swings as planned, before touch-downs
    held: frozenset[int] = frozenset()  # carrying: legs holding the load (their feet follow the body)
    pitch: Quintic | None = None  # body rpy pitch (stairs); None: level

    def __post_init__(self) -> None:
        if not self.planned:
            self.planned = dict(self.swings)

    @property
    def t_end_s(self) -> float:
        return self.t_start_s + self.duration_s


@dataclass
class _Request:
    command: BodyVelocity = field(default_factory=BodyVelocity)
    gait: Gait = Gait.TRIPOD
    params: GaitParams = field(default_factory=lambda: DEFAULT_PARAMS[Gait.TRIPOD])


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
        self._request = _Request()
        self._feet_w = np.zeros((N_LEGS, 3))
        self._last_swing = np.full(N_LEGS, -1)
        self._table_index = 0
        self._step: _Step | None = None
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
        return 0.0 if self._step is None else self._pitch_end(self._step)[0]

    @staticmethod
    def _stairs_active(gait: Gait) -> bool:
        return gait is Gait.STAIRS

    @staticmethod
    def _pitch_end(step: _Step) -> tuple[float, float, float]:
        if step.pitch is None:
            return 0.0, 0.0, 0.0
        p, v, a = step.pitch(step.duration_s)
        return float(p[0]), float(v[0]), float(a[0])

    def _pitch_to(self, prev: _Step, pitch_rad: float | None, duration_s: float) -> Quintic | None:
        """Pitch from the end of ``prev`` to rest at ``pitch_rad`` (None: coast to rest where it goes);
        None when the body is and stays level."""
        p, v, a = self._pitch_end(prev)
        end = p + 0.5 * v * duration_s if pitch_rad is None else pitch_rad
        if prev.pitch is None and end == 0.0:
            return None
        return Quintic.through([p], [v], [a], [end], [0.0], [0.0], duration_s)

    def _stairs_walking(self, profile: StairProfile, yaw_rad: float) -> float:
        """The way the operator walks along the stairs: +1, -1, or 0 (standing, turning). From the request:
        a step's own command is zero when its stride was shortened to nothing at the reach."""
        heading = math.cos(yaw_rad - profile.heading_rad)
        return float(np.sign(self._request.command.vx_mps * heading)) if abs(heading) > 0.5 else 0.0

    def _make_stairs_step(
        self,
        prev: _Step,
        index: int,
        params: GaitParams,
        swing_legs: frozenset[int],
        command: BodyVelocity,
        duration_s: float,
    ) -> _Step:
        """A stairs step: x, y, yaw as a walking step; hip-plane z and pitch from the tread profile, swing
        feet onto the treads' safe parts, apexes clearing the highest tread on the way."""
        profile = self._stairs or FLAT
        cfg, r = self._stairs_config, self.geom.leg.foot_radius_m
        pos0, vel0, acc0 = self._body_end_state(prev)
        rear_reach = float(np.abs(self._nominal_xy[:, 0]).max()) + cfg.edge_margin_m
        cycle_step = (
            PHASE_TABLES[Gait.STAIRS].steps.index(swing_legs) if swing_legs in PHASE_TABLES[Gait.STAIRS].steps else 0
        )
        if cycle_step == 0:  # up or down changes only between cycles: every leg swings once in each
            self._stairs_down = descending(profile, pos0[:2], float(pos0[3]), rear_reach)
        down = self._stairs_down
        swing_legs = swing_legs_for(cycle_step, down)
        step = self._make_step(prev, index, Gait.STAIRS, params, swing_legs, command, duration_s, stairs=False)
        pos1, vel1, _ = step.body(duration_s)
        stance_s = PHASE_TABLES[Gait.STAIRS].stance_steps * params.step_period_s
        mid_xy, mid_yaw = advance_pose(pos1[:2], pos1[3], command, 0.5 * stance_s)
        lookahead = math.copysign(0.5 * profile.min_run_m, command.vx_mps) if command.vx_mps else 0.0
        lookahead = min(max(lookahead, -MAX_LOOKAHEAD_M), MAX_LOOKAHEAD_M)
        mid_z, mid_pitch = body_pose_on_stairs(
            profile, self.geom, mid_xy, mid_yaw, params.body_height_m, cfg.pitch_gain, lookahead
        )
        swings: dict[int, Trajectory] = {}
        walking = self._stairs_walking(profile, float(pos0[3]))
        for leg in swing_legs:
            shift = -cfg.descent_shift_m if down else cfg.support_shift_m
            aim = aim_foot_xy(self.geom, leg, np.array([*mid_xy, mid_z]), mid_yaw, mid_pitch, self._cog_body, shift)
            start = self._feet_w[leg].copy()
            if walking and (profile.along_m(aim) - profile.along_m(start[:2])) * walking < 0.0:
                # the body lags (a stride shortened at the reach): a foot that would step back, perhaps down a
                # tread, stays instead (measured on stairs.ply: the middle pair stepped down while the front
                # pair swung, and the robot toppled forward onto them)
                aim = start[:2]
            target = foothold_on_stairs(profile, aim, r, cfg.edge_margin_m, start[:2])
            apex = swing_apex_m(profile, start, target, r, params.step_height_m)
            swings[leg] = SwingTrajectory(start, target, params.step_height_m, duration_s, apex_z_m=apex)
        pos1[2], pitch1 = body_pose_on_stairs(
            profile, self.geom, pos1[:2], float(pos1[3]), params.body_height_m, cfg.pitch_gain, lookahead
        )
        body = Quintic.through(pos0, vel0, acc0, pos1, vel1, np.zeros(4), duration_s)
        return replace(step, body=body, swings=swings, planned={}, pitch=self._pitch_to(prev, pitch1, duration_s))

    def sense_touch_down(self, landing_depth_m: float | None) -> None:
        """Switch touch-down sensing on (swings reach ``landing_depth_m`` below the expected ground,
        late feet seek the ground) or off (None: swings end on the expected ground, contact is ignored)."""
        if landing_depth_m is not None and not (math.isfinite(landing_depth_m) and 0.0 <= landing_depth_m <= 0.05):
            raise ValueError(f"landing depth must be in [0, 0.05] m, got {landing_depth_m!r}")
        self._landing_depth_m = landing_depth_m

    def move_supports(self, dz_w_m: Array) -> None:
        """Move the supports' footholds (feet standing or held where they touched down) by ``dz_w_m`` (6,)
        in z: the compliance block's stance load offsets, handed over when it stops, so that the feet's
        commands do not jump (a foot that reached down to its share of the load stays there)."""
        dz = np.asarray(dz_w_m, dtype=float)
        swings = {} if self._step is None else self._step.swings
        for leg in range(N_LEGS):
            if leg not in swings:
                self._feet_w[leg, 2] += dz[leg]
            elif isinstance(swings[leg], HoldTrajectory):
                swings[leg] = HoldTrajectory(swings[leg].end_w_m + np.array([0.0, 0.0, dz[leg]]))

    def land(self, time_s: float, leg: int, foot_w_m: Array) -> bool:
        """A swing foot has touched down at ``foot_w_m`` (its actual position, planner frame): from now it
        holds there and supports. Ends a seek step once its last seeking foot is down. False if not swinging."""
        step = self._step
        if step is None or leg not in step.swings or isinstance(step.swings[leg], HoldTrajectory):
            return False
        foot = np.array(foot_w_m, dtype=float)
        height = float(foot[2] - self._expected_ground_z(foot[:2]))
        step.swings[leg] = HoldTrajectory(foot)
        if height > EARLY_TOLERANCE_M:
            self._events.append(PlannerEvent(time_s, "early", f"leg {leg + 1} touched down {height:.3f} m early"))
        elif step.seeking:
            self._events.append(PlannerEvent(time_s, "seek", f"leg {leg + 1} touched down {-height:.3f} m low"))
        if step.seeking and all(isinstance(s, HoldTrajectory) for s in step.swings.values()):
            step.duration_s = max(time_s - step.t_start_s, 1e-6)  # the next step starts now
        return True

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

    def _expected_ground_z(self, xy_m: Array) -> float:
        """Where a foot at ``xy_m`` is expected to meet the ground (foot-sphere centre z): the flat ground the
        plan trusts, also walking blind (touch-down sensing finds the ground; rubble lies on a floor); with a
        map the map's height, or where it lacks the spot the plane through the footholds (feet at their
        measured positions; backend.control.local_ground), which carries a slope on ahead. A hole deeper than
        a foot can seek (the gap's trench) is no foothold: the swings step off it (``_off_holes``), and where
        no solid spot is near, this plans on the plane (planned at the trench's bottom, the robot fell into
        it at 2.1 m on gap.pcd, measured)."""
        if self._landing_depth_m is None or not self._mapped:
            return self._ground_z
        assert self._map is not None
        z = float(self._map.foot_z(np.asarray(xy_m, dtype=float)[:2])[0])
        plane = self._ground_plane().height_at(xy_m)
        return z if math.isfinite(z) and z > plane - MAX_SEEK_DEPTH_M else plane

    def _ground_plane(self) -> GroundPlane:
        """The plane through the footholds as they stand, fitted once per change of them (a step's planning
        asks for it for every candidate and swing leg)."""
        feet = self.footholds_w_m
        key = feet.tobytes()
        if key != self._plane_key:
            self._plane, self._plane_key = fit_ground_plane(feet), key
        assert self._plane is not None
        return self._plane

    @property
    def blind(self) -> bool:
        """No terrain map is set: the swings expect the flat ground at z = 0 of the planner's frame."""
        return self._map is None

    @property
    def _mapped(self) -> bool:
        return self._map is not None and self._map_calibrated

    def _over_hole(self, xy_m: Array) -> bool:
        """With a map: part of a foothold at ``xy_m`` (within HOLE_MARGIN_M of the foot) drops deeper than a
        foot can seek below the footholds' plane."""
        if self._landing_depth_m is None or not self._mapped:
            return False
        assert self._map is not None
        lowest = self._map.lowest_z(xy_m, self.geom.leg.foot_radius_m + HOLE_MARGIN_M)
        return math.isfinite(lowest) and lowest < self._ground_plane().height_at(xy_m) - MAX_SEEK_DEPTH_M

    def _off_holes(self, xy_m: Array, heading: Array) -> Array:
        """A foothold moved along the heading (nearest first, either way, up to MAX_FOOTHOLD_SHIFT_M) off a hole
        the map shows; unmoved when it is on solid ground or no nearby spot is."""
        if not self._over_hole(xy_m):
            return xy_m
        for k in range(1, round(MAX_FOOTHOLD_SHIFT_M / FOOTHOLD_SEARCH_STEP_M) + 1):
            for sign in (-1.0, 1.0):
                candidate = xy_m + sign * k * FOOTHOLD_SEARCH_STEP_M * heading
                if not self._over_hole(candidate):
                    return candidate
        return xy_m

    def _off_edges(self, xy_m: Array) -> Array:
        """With a map: a foothold moved (nearest first, at most MAX_EDGE_SHIFT_M) off a brick's edge, where
        the map under the foot and EDGE_MARGIN_M around it spans more than EDGE_STEP_M (a ball foot on an
        edge slides off it as it loads); unmoved on even ground or when no even spot is near."""
        if self._landing_depth_m is None or not self._mapped:
            return xy_m
        assert self._map is not None
        radius = self.geom.leg.foot_radius_m + EDGE_MARGIN_M
        if not self._map.height_range(xy_m, radius)[0] > EDGE_STEP_M:
            return xy_m
        candidates = xy_m + _EDGE_OFFSETS
        spans = self._map.height_range(candidates, radius)
        even = np.flatnonzero(spans <= EDGE_STEP_M)
        return candidates[even[0]] if even.size else xy_m

    def _swing_over_line_m(self, start_w_m: Array, end_w_m: Array, step_height_m: float) -> float | None:
        """With a map, a walking swing's lift over the straight line from its start to its end: the step
        height, or SWING_CLEARANCE_M over whatever the map shows above that line on the way; None where the
        way is unmapped (:meth:`_swing_apex_z` decides there)."""
        if not self._mapped:
            return None
        assert self._map is not None
        fractions, ground = self._map.path_z(start_w_m[:2], end_w_m[:2])
        if not np.isfinite(ground).all():
            return None
        line = start_w_m[2] + fractions * (end_w_m[2] - start_w_m[2])
        return max(step_height_m, MIN_LIFT_M, float(np.max(ground - line)) + SWING_CLEARANCE_M)

    def _swing_apex_z(self, start_w_m: Array, target_xy_m: Array, ground_z_m: float, step_height_m: float) -> float:
        """A sensing swing's apex: ``step_height_m`` over the expected ground at its end, MIN_LIFT_M over its
        start, and SWING_CLEARANCE_M over whatever the map shows on its way."""
        apex = max(float(start_w_m[2]) + MIN_LIFT_M, ground_z_m + step_height_m)
        if self._mapped:
            assert self._map is not None
            top = self._map.path_top_z(start_w_m[:2], target_xy_m)
            if math.isfinite(top):
                apex = max(apex, top + SWING_CLEARANCE_M)
        return apex

    def _slope_pitch(self, yaw_rad: float) -> float:
        """The body's rpy pitch on the local ground [rad] (nose up on an up-slope): the plane's slope along
        the heading beyond the deadband, times the gain; 0 without touch-down sensing and a map (flat ground,
        or blind on rubble, whose footholds' random tilts are no slope)."""
        if self._landing_depth_m is None or not self._mapped:
            return 0.0
        gradient = self._ground_plane().gradient
        slope = math.atan(gradient[0] * math.cos(yaw_rad) + gradient[1] * math.sin(yaw_rad))
        excess = max(abs(slope) - math.radians(self.config.slope_pitch_deadband_deg), 0.0)
        return -math.copysign(self.config.slope_pitch_gain * excess, slope)

    def _body_z(self, body_height_m: float, body_xy_m: Array) -> float:
        """The body's planned z: ``body_height_m`` above the ground under ``body_xy_m``: the flat ground the
        plan trusts; with touch-down sensing and a map the plane through the footholds (what the legs stand
        on, not a brick the map shows under the belly); blind, the footholds' mean height."""
        if self._landing_depth_m is None:
            return body_height_m
        if self._mapped:
            return body_height_m + self._ground_plane().height_at(body_xy_m) - self._ground_z
        return body_height_m + float(np.mean(self.footholds_w_m[:, 2])) - self._ground_z  # blind: the mean foothold

    @property
    def footholds_w_m(self) -> Array:
        """Where each foot stands or last stood (6, 3): touched-down feet at their actual position."""
        feet = self._feet_w.copy()
        if self._step is not None:
            for leg, swing in self._step.swings.items():
                if isinstance(swing, HoldTrajectory):
                    feet[leg] = swing.end_w_m
        return feet

    # --- operator side -------------------------------------------------------------
    def request(self, command: BodyVelocity, gait: Gait | None = None, params: GaitParams | None = None) -> None:
        """New command, gait and/or parameters: they take effect at the next step boundary.

        Without ``params`` a gait change brings that gait's defaults, and the same gait keeps its parameters.
        """
        new_gait = gait or self._request.gait
        if params is None:
            params = self._request.params if new_gait == self._request.gait else DEFAULT_PARAMS[new_gait]
        self._request = _Request(command, new_gait, params)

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
        self._step = _Step(0, time_s, HOLD_STEP_S, req.gait, req.params, frozenset(), body, {}, BodyVelocity())

    def touch_down(
        self, time_s: float, reason: str, body_height_m: float | None = None, step_out_w_m: Array | None = None
    ) -> bool:
        """Interrupt the current step now: swing feet land where they are (moved by ``step_out_w_m``,
        world x-y, as far as the workspace allows: a step into the push widens the support), and the
        body comes to rest, no higher than ``body_height_m`` (a lower body shortens the lever of a push).

        Feet already landing are re-aimed once when a step-out is asked for. The next step is planned
        as usual (with whatever gait is then requested). Returns False when there is nothing to do.
        """
        step = self._step
        if step is None or not step.swings or step.held:  # carrying: a static crawl finishes its step
            return False
        landing = not any(isinstance(s, SwingTrajectory) for s in step.swings.values())
        if landing and (step_out_w_m is None or step.stepped_out):
            return False
        tau = time_s - step.t_start_s
        pos, vel, acc = step.body(tau)
        rest = pos.copy()
        rest[:3] += vel[:3] * TOUCH_DOWN_S / 2.0  # a quintic stop covers half of v*T
        rest[3] += vel[3] * TOUCH_DOWN_S / 2.0
        if body_height_m is not None:
            rest[2] = min(rest[2], body_height_m)
        zero = np.zeros(4)
        body = Quintic.through(pos, vel, acc, rest, zero, zero, TOUCH_DOWN_S)
        step_out = np.zeros(2) if step_out_w_m is None else np.asarray(step_out_w_m, dtype=float)[:2]
        current = {leg: swing(tau) for leg, swing in step.swings.items() if not isinstance(swing, HoldTrajectory)}
        held = {leg: swing for leg, swing in step.swings.items() if isinstance(swing, HoldTrajectory)}
        if not current:
            return False
        for scale in (1.0, 0.5, 0.0):  # the largest step-out whose landing is reachable
            landings: dict[int, Trajectory] = dict(held)
            for leg, (foot, foot_vel) in current.items():
                target_xy = foot[:2] + scale * step_out
                target = np.array([*target_xy, self._expected_ground_z(target_xy)])
                if self._stairs_active(step.gait):  # on a tread's safe part, not straight down onto a nosing
                    cfg, r = self._stairs_config, self.geom.leg.foot_radius_m
                    lift_off = self._feet_w[leg][:2]
                    target = foothold_on_stairs(self._stairs or FLAT, target[:2], r, cfg.edge_margin_m, lift_off)
                landings[leg] = LandingTrajectory(foot, foot_vel, target, TOUCH_DOWN_S)
            candidate = _Step(
                step.index,
                time_s,
                TOUCH_DOWN_S,
                step.gait,
                step.params,
                frozenset(),
                body,
                landings,
                BodyVelocity(),
                stepped_out=scale > 0.0,
                pitch=self._pitch_to(step, None, TOUCH_DOWN_S) if step.pitch is not None else None,
            )
            if scale == 0.0 or self._check(candidate)[0] is None:
                break
        if landing and not candidate.stepped_out:
            return False  # no reachable step-out: let the landing run on
        legs = ", ".join(str(leg + 1) for leg in sorted(landings))
        moved = (
            f", stepping {np.hypot(*step_out) * scale:.2f} m into the push" if scale > 0.0 and step_out.any() else ""
        )
        self._emit(time_s, "touchdown", f"legs {legs} put down{moved}: {reason}")
        self._step = candidate
        return True

    def update(self, time_s: float, contact: tuple[bool, ...] | None = None) -> PlannedState:
        """The plan at ``time_s``; re-plans first when a step boundary has been reached.

        ``contact`` (per foot, from the stability observer) is used with touch-down sensing: a swing
        that ends without contact is rolled on downward (a seek step) instead of becoming a support.
        """
        if self._step is None:
            raise RuntimeError("GaitPlanner.update before reset")
        self._contact = contact
        while time_s >= self._step.t_end_s - 1e-9:
            late, lost = self._finish_step(self._step)
            if self._map is not None:  # the map's height against the footholds, as they now stand
                self._map_calibrated = self._map.calibrate(self.footholds_w_m)
            self._step = self._seek_step(self._step, late, lost) if late or lost else self._plan_step(self._step)
            if self._step.swings:
                self._made_room = False  # a foot moved: the room step has been used
        return self._evaluate(self._step, time_s)

    def hold_at_boundary(self, contact: tuple[bool, ...] | None) -> None:
        """The next step's plan is not ready at the current step's end (backend.control.plan_ahead): finish
        the step with ``contact`` and hold the stance for HOLD_STEP_S (no foot moves, the body comes to rest);
        the step after is planned from the hold. Late feet stand where their swings ended meanwhile."""
        step = self._step
        if step is None:
            raise RuntimeError("GaitPlanner.hold_at_boundary before reset")
        self._contact = contact
        self._finish_step(step)
        if self._map is not None:
            self._map_calibrated = self._map.calibrate(self.footholds_w_m)
        self._step = self._hold_step(step, step.index + 1, step.gait, step.params)

    # --- planning ----------------------------------------------------------------------
    def _finish_step(self, step: _Step) -> tuple[frozenset[int], frozenset[int]]:
        """Commit the step's footholds; returns the feet that should have touched down but did not and, on a
        map in the gaits that stand on four feet or more, the supports that bear no load (on
        bricks.laz two rear feet hung clear of the bricks as planned supports, and a front foot lifted over
        the three that carried the robot). A foot whose seek found no ground is not sent down again until it
        touches or swings."""
        late = set()
        sensing = self._landing_depth_m is not None and self._contact is not None
        if sensing:
            assert self._contact is not None
            self._ungrounded -= {leg for leg in range(N_LEGS) if self._contact[leg]}
        for leg, swing in step.swings.items():
            self._feet_w[leg] = swing.end_w_m
            if isinstance(swing, SwingTrajectory | HoldTrajectory):  # an interrupted swing still owes its step
                self._last_swing[leg] = step.index
                self._ungrounded.discard(leg)
            if sensing and not isinstance(swing, HoldTrajectory) and leg not in step.held and not self._contact[leg]:
                late.add(leg)
        if step.seeking and late:  # reached as deep as it may: support where it is
            legs = ", ".join(str(leg + 1) for leg in sorted(late))
            self._emit(step.t_end_s, "late", f"legs {legs} found no ground within reach: support where they are")
            self._ungrounded |= late
            return frozenset(), frozenset()
        lost: frozenset[int] = frozenset()
        if sensing and self._mapped and len(step.swing_legs) <= 2 and not step.held:  # four or more stand
            assert self._contact is not None
            standing = {leg for leg in range(N_LEGS) if leg not in step.swings}
            lost = frozenset(leg for leg in standing if not self._contact[leg]) - self._ungrounded
        return frozenset(late), lost

    def _seek_step(self, prev: _Step, late: frozenset[int], lost: frozenset[int] = frozenset()) -> _Step:
        """Late touch-down: the body comes to rest and the late feet (and the supports that bear no load,
        ``lost``) reach on down, as deep as the workspace allows (at most MAX_SEEK_DEPTH_M), until they touch
        (``land``) or reach the bottom."""
        index = prev.index + 1
        late = late | lost
        for depth in SEEK_DEPTHS_M:
            duration = 1.875 * depth / SEEK_PEAK_SPEED_MPS  # rest-to-rest quintic peak speed 1.875 d / T
            hold = self._hold_step(prev, index, prev.gait, prev.params, duration)
            swings: dict[int, Trajectory] = {}
            for leg in late:
                start = self._feet_w[leg].copy()
                swings[leg] = LandingTrajectory(start, np.zeros(3), start - [0.0, 0.0, depth], duration)
            candidate = replace(hold, swing_legs=frozenset(late), swings=swings, seeking=True, planned={})
            if self._check(candidate)[0] is None:
                for leg in sorted(late):
                    why = "bears no load" if leg in lost else "not down at the end of its swing"
                    message = f"leg {leg + 1} {why}: reaching down up to {depth:.2f} m"
                    self._events.append(PlannerEvent(prev.t_end_s, "late", message))
                return candidate
        self._emit(prev.t_end_s, "late", "late feet cannot reach lower: support where they are")
        return self._plan_step(prev)

    def _body_end_state(self, step: _Step) -> tuple[Array, Array, Array]:
        return step.body(step.duration_s)

    def _limit_command(self, command: BodyVelocity, gait: Gait, params: GaitParams, time_s: float) -> BodyVelocity:
        """Scale the command so that no foot's stance travel exceeds the stride limit."""
        stance_s = PHASE_TABLES[gait].stance_steps * params.step_period_s
        v = np.array([command.vx_mps, command.vy_mps])
        w = command.yaw_rate_rad_s
        travel = v + w * np.column_stack([-self._nominal_xy[:, 1], self._nominal_xy[:, 0]])  # v + w x r
        worst = float(np.linalg.norm(travel, axis=1).max()) * stance_s
        if worst <= params.stride_limit_m:
            self._last_message.pop("clamped", None)
            return command
        k = params.stride_limit_m / worst
        self._emit(
            time_s,
            "clamped",
            f"command limited to {k:.0%} ({gait.value}: stride {worst:.2f} m exceeds {params.stride_limit_m:.2f} m)",
        )
        return command.scaled(k)

    def _transition_order(
        self, gait: Gait, params: GaitParams, body_xy: Array, command: BodyVelocity, yaw: float
    ) -> list[int]:
        """The order of the new gait's first steps after a gait change (each once), chosen for the widest
        worst-case margin: the body's ground projection to the edges of the support polygon, at the
        start and end of every step (the edge distance is concave along a straight path, so the ends
        bound it), the feet standing where the old gait left them until they step, then landing where
        :meth:`_make_step` puts them. Orders tried: every permutation for up to three steps, else the
        table's rotations. Ties go to the table's order from the step whose legs swung longest ago."""
        table = PHASE_TABLES[gait]
        n, T = table.n_steps, params.step_period_s
        v = yaw_rotation(yaw)[:2, :2] @ np.array([command.vx_mps, command.vy_mps])
        stance_s = table.stance_steps * T
        rot = yaw_rotation(yaw)[:2, :2]
        if n <= 3:
            orders = [list(p) for p in itertools.permutations(range(n))]
        else:
            orders = [[(k + j) % n for j in range(n)] for k in range(n)]
        stale = self._choose_table_index(gait, 0)
        best, best_key = orders[0], (-math.inf, -math.inf)
        for order in orders:
            feet = self._feet_w[:, :2].copy()
            xy, worst = np.asarray(body_xy, dtype=float), math.inf
            for k in order:
                legs = table.steps[k]
                support = [leg for leg in range(N_LEGS) if leg not in legs]
                hull = convex_hull(feet[support])
                end = xy + v * T
                worst = min(worst, *(float(edge_distances(p, hull).min()) for p in (xy, end)))
                for leg in legs:
                    feet[leg] = end + v * 0.5 * stance_s + rot @ self._nominal_xy[leg]
                xy = end
            key = (min(worst, TRANSITION_MARGIN_M), 1.0 if order[0] == stale else 0.0)
            if key > best_key:
                best, best_key = order, key
        return best

    def _choose_table_index(self, gait: Gait, index: int) -> int:
        """Start a new gait with the step whose legs swung longest ago."""
        steps = PHASE_TABLES[gait].steps
        scores = [min(index - self._last_swing[leg] for leg in legs) for legs in steps]
        return int(np.argmax(scores))

    def _nominal_places(self, body_xy: Array, yaw: float) -> Array:
        """The feet's nominal places (6, 2) under a body at ``body_xy`` with heading ``yaw``."""
        return body_xy + self._nominal_xy @ yaw_rotation(float(yaw))[:2, :2].T

    def _legs_off_nominal(self, body_xy: Array, yaw: float) -> frozenset[int]:
        """Feet further than ``stand_tolerance_m`` (x-y) from their nominal place under the body."""
        nominal = self._nominal_places(body_xy, yaw)
        off = np.linalg.norm(self._feet_w[:, :2] - nominal, axis=1) >= self.config.stand_tolerance_m
        return frozenset(np.flatnonzero(off).tolist())

    def _plan_step(self, prev: _Step) -> _Step:
        req = self._request
        t0, index = prev.t_end_s, prev.index + 1
        if self.carry.wants(req.gait):
            return self._carry_step(prev, index)
        gait, params = req.gait, req.params
        command = self._limit_command(req.command, gait, params, t0)
        pos, vel, _ = self._body_end_state(prev)
        if req.gait != prev.gait:
            self._transition = self._transition_order(gait, params, pos[:2], command, float(pos[3]))
            self._emit(t0, "gait", f"gait {prev.gait.value} -> {req.gait.value}")
            self._tidying = self._stairs_active(gait)
        if self._hold_swings:
            return self._hold_step(prev, index, gait, params)
        if self._tidying:
            # The stairs gait's cycle assumes its stance: a foot left 0.37 m behind by the approach stalled it
            # for 33 s ("leg 1 U2 cone", stairs.ply, docs/performance.md).
            tidy = self._mend_step(prev, index, gait, params, params.step_period_s)
            if tidy is not None:
                return tidy
            self._tidying = False
        if not command.is_zero:
            self._closed.clear()
        elif float(np.abs(vel).max()) < 1e-6:
            # Stopped: close the stance (feet to nominal) with one step per leg at most, then stand. With
            # touch-down sensing a foot stops where it meets the ground, so a closing step need not bring it
            # within the tolerance; stepping again would only repeat that. The body height settles (the
            # footholds moved) without a step.
            if not self._legs_off_nominal(pos[:2], pos[3]) - self._closed:
                settle = self._settle_step(prev, index, gait, params)
                if settle is not None:
                    return settle
        raised, self._raised = self._raised, None
        if raised is not None and gait == prev.gait and not self._transition:
            # the step a raise step made room for, at the raised height; the cycle then goes on where it was
            return self._feasible_step(prev, index, gait, raised[1], raised[0], command)
        if self._transition:
            self._table_index = self._transition.pop(0)
        swing_legs = PHASE_TABLES[gait].steps[self._table_index]
        step = self._feasible_step(prev, index, gait, params, swing_legs, command)
        self._table_index = (self._table_index + 1) % PHASE_TABLES[gait].n_steps
        if command.is_zero and float(np.abs(vel).max()) < 1e-6:
            self._closed |= swing_legs
        return step

    def _carry_step(self, prev: _Step, index: int) -> _Step:
        """Carrying gaits: the carrying planner proposes the step, this planner checks it (stretching it
        when the screws are too slow, shortening a swing that cannot reach) and holds still otherwise."""
        req = self._request
        pos, vel, _ = self._body_end_state(prev)
        c, s = math.cos(pos[3]), math.sin(pos[3])
        v_xy = np.array(
            [c * req.command.vx_mps - s * req.command.vy_mps, s * req.command.vx_mps + c * req.command.vy_mps]
        )
        state = dict(time_s=prev.t_end_s, body_pos=pos, body_vel=vel, feet_w_m=self._feet_w, gait=req.gait)
        state |= dict(params=req.params, velocity_xy_mps=v_xy, ground_z_m=self._ground_z)
        longer, first_bad = self.config.max_step_stretch, None
        for stretch, scale in ((1.0, 1.0), (longer, 1.0), (longer, 0.6), (longer, 0.3), (longer, 0.0)):
            seg = self.carry.propose(**state, stretch=stretch, stride_scale=scale)
            if scale < 1.0 and (seg.kind not in ("swing", "shift") or not seg.held):
                break  # only a crawl's swing (its travel) or shift (its COG margin) can be shortened
            command = req.command if seg.kind in ("shift", "swing") else BodyVelocity()
            feet = dict(seg.feet)
            step = _Step(
                index,
                prev.t_end_s,
                seg.duration_s,
                seg.gait,
                req.params,
                seg.swing_legs,
                seg.body,
                feet,
                command,
                held=seg.held,
            )
            bad, ratio = self._check(step)
            if bad is None and ratio <= 1.0 + 1e-9:
                if scale < 1.0:
                    what = "swing shortened" if seg.kind == "swing" else "COG margin reduced"
                    self._emit(prev.t_end_s, "stride", f"carry {what} ({scale:.0%}): {first_bad}")
                break
            first_bad = first_bad or bad or "screw speed"
        if bad is not None or ratio > 1.0 + 1e-9:
            self._emit(prev.t_end_s, "carry", f"carry {seg.kind} not feasible ({bad or 'screw speed'}): holding still")
            seg = self.carry.rest(pos, CARRY_RETRY_S, self.carry.carrying or req.gait)
            step = _Step(
                index,
                prev.t_end_s,
                seg.duration_s,
                seg.gait,
                req.params,
                frozenset(),
                seg.body,
                dict(seg.feet),
                BodyVelocity(),
                held=seg.held,
            )
        if seg.gait != prev.gait:
            self._emit(prev.t_end_s, "gait", f"gait {prev.gait.value} -> {seg.gait.value}")
        if seg.message is not None:
            self._emit(prev.t_end_s, "carry", seg.message)
        self.carry.commit(seg, prev.t_end_s, step.body(step.duration_s)[0], self._feet_w)
        return step

    def _hold_step(
        self,
        prev: _Step,
        index: int,
        gait: Gait,
        params: GaitParams,
        duration_s: float = HOLD_STEP_S,
        height_m: float | None = None,
        shift_m: Array | None = None,
    ) -> _Step:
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
        pitch = self._pitch_to(prev, None, duration_s)
        return _Step(index, prev.t_end_s, duration_s, gait, params, frozenset(), body, {}, BodyVelocity(), pitch=pitch)

    def _settle_step(self, prev: _Step, index: int, gait: Gait, params: GaitParams) -> _Step | None:
        """Standing: no foot moves, the body moves to its planned height (the footholds or the height
        asked for changed) no faster than SETTLE_SPEED_MPS. None when the workspace does not allow it."""
        pos, _, _ = self._body_end_state(prev)
        height = self._body_z(params.body_height_m, pos[:2])
        duration = max(HOLD_STEP_S, 1.875 * abs(height - pos[2]) / SETTLE_SPEED_MPS)  # quintic peak 1.875 d / T
        step = self._hold_step(prev, index, gait, params, duration, height_m=height)
        if duration > HOLD_STEP_S and self._check(step)[0] is not None:
            return None
        return step

    def _make_step(
        self,
        prev: _Step,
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
    ) -> _Step:
        """A walking step; ``reach`` < 1 moves each swing foot only that fraction of the way to its foothold
        (a partial step that brings a foot left far behind closer when the whole way cannot be reached);
        ``apex``: on a map the swings lift to a fixed apex, not over their lines (:meth:`_swing_to`)."""
        if stairs and self._stairs_active(gait):
            return self._make_stairs_step(prev, index, params, swing_legs, command, duration_s)
        pos0, vel0, acc0 = self._body_end_state(prev)
        T = duration_s
        yaw_end = pos0[3] + 0.5 * (vel0[3] + command.yaw_rate_rad_s) * T
        c, s = math.cos(yaw_end), math.sin(yaw_end)
        v_end_xy = np.array([c * command.vx_mps - s * command.vy_mps, s * command.vx_mps + c * command.vy_mps])
        vel1 = np.array([v_end_xy[0], v_end_xy[1], 0.0, command.yaw_rate_rad_s])
        pos1 = pos0 + 0.5 * (vel0 + vel1) * T
        pos1[2] = self._body_z(params.body_height_m, pos1[:2])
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
        pitch = self._pitch_to(prev, self._slope_pitch(float(pos1[3])), T)  # off the stairs: level, or a slope's
        return _Step(index, prev.t_end_s, T, gait, params, swing_legs, body, swings, command, pitch=pitch)

    def _check(self, step: _Step) -> tuple[str | None, float]:
        """(violated limit or None, worst actuator speed / screw speed) over samples of the step."""
        cfg = self.config
        return check_motion(
            self.geom,
            step.body,
            step.swings,
            self._feet_w,
            step.duration_s,
            samples=cfg.samples_per_step,
            stroke_margin_m=cfg.stroke_margin_m,
            cone_margin_deg=cfg.cone_margin_deg,
            pitch=step.pitch,
        )

    def _check_walk(self, step: _Step) -> tuple[str | None, float]:
        """:meth:`_check` of a walking step, with its support (:meth:`_support_violation`) and, on a map, the feet
        it leaves behind (:meth:`_behind_violation`) as limits too."""
        violation, speed_ratio = self._check(step)
        return violation or self._support_violation(step) or self._behind_violation(step), speed_ratio

    def _behind_violation(self, step: _Step) -> str | None:
        """With a map: why a walking step would carry the body so far that a standing foot ends more than
        MAX_BEHIND_M behind its place under the body (along the heading), further behind than it started; or
        None. (On bricks.laz feet that could not step fell behind while the others walked the body on, until
        all six stood 0.3-0.6 m behind their places, the front ones under the body's centre, and the robot
        stood 80 s on them and tipped forward.) Not near stairs the map shows: the stairs gait brings every
        foot to its place first, and held back on the approach in one-by-one, the robot fell at 1.62 m on
        stairs.ply (docs/performance.md)."""
        if not self._mapped or self._stairs is not None:
            return None
        stance = [leg for leg in range(N_LEGS) if leg not in step.swings]
        behind = []
        for t in (0.0, step.duration_s):
            pos = step.body(t)[0]
            heading = np.array([math.cos(float(pos[3])), math.sin(float(pos[3]))])
            places = self._nominal_places(pos[:2], float(pos[3]))[stance]
            behind.append((places - self._feet_w[stance, :2]) @ heading)
        worse = (behind[1] > MAX_BEHIND_M) & (behind[1] > behind[0] + 1e-9)
        if not worse.any():
            return None
        k = int(np.argmax(np.where(worse, behind[1], -np.inf)))
        return f"leg {stance[k] + 1} {behind[1][k]:.2f} m behind its place"

    def _support_violation(self, step: _Step) -> str | None:
        """Why a walking step would carry the body too near the edge of the feet that stand through it, or
        None: its ground projection must keep SUPPORT_MARGIN_M from every edge at the step's middle and end,
        or where it starts nearer, get no nearer; and no foot lifts with it nearer than LIFT_SUPPORT_MIN_M at
        the start. (Workspace and screw speed alone let the body walk on over feet that could not step: with
        the front pair 35 cm behind, the first step ended 3 cm outside its support, tested. Without the
        floor, a front foot among the bricks lifted with the body 4 mm outside the five feet left, "no
        nearer" at the middle and end, and the robot tipped over it.)"""
        stance = [leg for leg in range(N_LEGS) if leg not in step.swings]
        if len(stance) < 3 or self._stairs_active(step.gait):
            return None
        hull = convex_hull(self._feet_w[stance, :2])
        if len(hull) < 3:
            return None
        start, mid, end = (
            float(edge_distances(step.body(f * step.duration_s)[0][:2], hull).min()) for f in (0.0, 0.5, 1.0)
        )
        if start < LIFT_SUPPORT_MIN_M and step.swings:
            return f"body {start:.2f} m from the support's edge as a foot lifts"
        if min(mid, end) >= min(SUPPORT_MARGIN_M, start) - 1e-9:
            return None
        return f"body {min(mid, end):.2f} m from the support's edge"

    def _walk_step(
        self,
        prev: _Step,
        index: int,
        gait: Gait,
        params: GaitParams,
        swing_legs: frozenset[int],
        command: BodyVelocity,
        duration_s: float,
        reach: float = 1.0,
        apex: bool = False,
    ) -> tuple[_Step, str | None, float]:
        """A walking step and its :meth:`_check_walk`. On a map the swings lift over their lines
        (:meth:`_swing_over_line_m`), or with ``apex`` each to a fixed apex (:meth:`_swing_apex_z`)."""
        step = self._make_step(prev, index, gait, params, swing_legs, command, duration_s, reach=reach, apex=apex)
        return (step, *self._check_walk(step))

    def _feasible_step(
        self, prev: _Step, index: int, gait: Gait, params: GaitParams, swing_legs: frozenset[int], command: BodyVelocity
    ) -> _Step:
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
            return self._fallback_step(prev, index, gait, params, swing_legs, step.duration_s, violation)
        self._emit(prev.t_end_s, "stride", f"stride shortened to {lo:.0%}: {violation or 'screw speed'}")
        return best

    def _fallback_step(
        self,
        prev: _Step,
        index: int,
        gait: Gait,
        params: GaitParams,
        swing_legs: frozenset[int],
        duration_s: float,
        violation: str | None,
    ) -> _Step:
        """No stride fits. In turn: keep only the body's momentum; swing the feet part of the way
        (PARTIAL_REACHES); a low step from the standing height (on a map also with its swings to a fixed apex);
        on a map, the body raised first (:meth:`_raise_step`); one foot far from its place steps alone
        (:meth:`_mend_step`); the body moves to give a leg room (:meth:`_room_step`); else skip the step and
        bring the body to its standing height. (Bringing the body back over the middle of its feet before a low
        step was tried: rubble.pcd 1.36 -> 0.51 m, gap.pcd 1.65 -> 1.30 m in auto.)"""

        t0, stairs = prev.t_end_s, self._stairs_active(gait)
        best, bad, _ = self._walk_step(prev, index, gait, params, swing_legs, BodyVelocity(), duration_s)
        if bad is None:
            self._emit(t0, "stride", f"stride shortened to 0%: {violation or 'screw speed'}")
            return best
        if not stairs:
            for reach in PARTIAL_REACHES:
                partial, short, _ = self._walk_step(
                    prev, index, gait, params, swing_legs, BodyVelocity(), duration_s, reach=reach
                )
                if short is None:
                    self._emit(t0, "stride", f"partial step ({reach:.0%} of the way): {bad}")
                    return partial
            low = replace(
                params, step_height_m=0.5 * params.step_height_m, body_height_m=self.geom.body.standing_height_m
            )
            best, bad, _ = self._walk_step(prev, index, gait, low, swing_legs, BodyVelocity(), duration_s)
            if bad is None:
                self._emit(t0, "stride", f"stride shortened to 0%: {violation or 'screw speed'}")
                return best
            if self._mapped and self._landing_depth_m is not None:
                # Last, the low step with its swings to a fixed apex: standing level on a uniform 12 deg
                # slope, every step over the line took leg 1's actuator 2 to its stroke end mid-swing and the
                # robot never took its first step; this one fits. (Tried first, before the stride was cut,
                # the apex changed other steps on bricks.laz: 2 of 5 starts crossed instead of 4.)
                apex, high, _ = self._walk_step(
                    prev, index, gait, low, swing_legs, BodyVelocity(), duration_s, apex=True
                )
                if high is None:
                    self._emit(t0, "stride", f"stride shortened to 0%, swings to a fixed apex: {bad}")
                    return apex
            raise_ = self._raise_step(prev, index, gait, params, swing_legs, duration_s)
            if raise_ is not None:
                return raise_
        mend = self._mend_step(prev, index, gait, params, duration_s)
        if mend is not None:
            return mend
        room = self._room_step(prev, index, gait, params)
        if room is not None:
            self._tidying = self._made_room = True  # next, the feet far from their places step there first
            return room
        if stairs or self._made_room:
            # the room a room step made stays until a foot uses it: going back to the standing height undid a
            # "body z +3 cm" every other step on bricks.laz for 50 s (docs/performance.md)
            self._emit(t0, "stride", f"step {index} skipped: {bad}")
            return self._hold_step(prev, index, gait, params, params.step_period_s)
        self._emit(t0, "stride", f"step {index} skipped: {bad}; body back to standing height")
        pos = self._body_end_state(prev)[0]
        height = self._body_z(self.geom.body.standing_height_m, pos[:2])
        return self._hold_step(prev, index, gait, params, params.step_period_s, height_m=height)

    def _mend_step(self, prev: _Step, index: int, gait: Gait, params: GaitParams, duration_s: float) -> _Step | None:
        """No step of the cycle fits (a foot left far behind at a stroke end or cone limit makes every step
        infeasible): the body holds, and the foot furthest (at least MEND_MIN_M) from its place under the
        body steps there alone; None when no single foot's step fits. On the stairs its place is the
        stairs gait's aim, on the tread's safe part, and never back onto another tread. (Without it
        stairs.ply stalled to the time limit under three unrelated changes to the approach, "step N
        skipped: leg 1 U2 cone" every 3 s, and ramp.laz with its front feet 0.2-0.4 m behind,
        "leg 4 actuator 1 stroke"; docs/performance.md.)"""
        stairs = self._stairs_active(gait)
        hold = self._hold_step(prev, index, gait, params, duration_s)
        pos = hold.body(duration_s)[0]
        yaw = float(pos[3])
        if stairs:
            pitch = self._pitch_end(hold)[0]  # where the hold comes to rest
            cfg = self._stairs_config
            shift = -cfg.descent_shift_m if self._stairs_down else cfg.support_shift_m
            aims = [aim_foot_xy(self.geom, leg, pos[:3], yaw, pitch, self._cog_body, shift) for leg in range(N_LEGS)]
        else:
            aims = list(self._nominal_places(pos[:2], yaw))
        behind = [float(np.linalg.norm(aims[leg] - self._feet_w[leg, :2])) for leg in range(N_LEGS)]
        for leg in sorted(range(N_LEGS), key=lambda k: -behind[k]):
            if behind[leg] < MEND_MIN_M:
                break
            for reach in (1.0, *PARTIAL_REACHES):  # part of the way: a foot far behind may not lift there
                aim = self._feet_w[leg, :2] + reach * (aims[leg] - self._feet_w[leg, :2])
                swing = (self._stairs_mend_swing if stairs else self._mend_swing)(leg, aim, yaw, params, duration_s)
                if swing is None:
                    break
                candidate = replace(hold, swing_legs=frozenset({leg}), swings={leg: swing}, planned={})
                if self._check_walk(candidate)[0] is None:  # (no support check on the stairs gait)
                    way = "" if reach == 1.0 else f" ({reach:.0%} of the way)"
                    self._emit(prev.t_end_s, "stride", f"step {index}: leg {leg + 1} steps alone to its place{way}")
                    return candidate
        return None

    def _raise_step(
        self, prev: _Step, index: int, gait: Gait, params: GaitParams, swing_legs: frozenset[int], duration_s: float
    ) -> _Step | None:
        """With a map, a step whose swings cannot lift over their way (a tall brick just ahead of a foot, the
        leg near its shortest on a low body): the body first rises by the least of RAISE_STEPS_M after which
        the step fits from there at that height, and that step comes next (``_raised``). None when no rise
        makes it fit. (Without it, on bricks.laz a front foot before a 10 cm brick, the body 5 cm low after a
        margin alarm, failed on "actuator 1 stroke" at the swing's start, while the other legs walked the body on
        until that foot was 0.6 m behind at its U2 cone: stalled for 140 s, docs/performance.md.)"""
        if not self._mapped or self._landing_depth_m is None:
            return None
        for dz in RAISE_STEPS_M:
            duration = max(HOLD_STEP_S, 1.875 * dz / SETTLE_SPEED_MPS)  # quintic peak 1.875 d / T
            hold = self._hold_step(prev, index, gait, params, duration, shift_m=np.array([0.0, 0.0, dz]))
            if self._check(hold)[0] is not None:
                return None
            high = replace(params, body_height_m=params.body_height_m + dz)
            if self._walk_step(hold, index + 1, gait, high, swing_legs, BodyVelocity(), duration_s)[1] is None:
                legs = ", ".join(str(leg + 1) for leg in sorted(swing_legs))
                self._emit(
                    prev.t_end_s, "stride", f"step {index}: body up {dz * 100:.0f} cm to lift leg {legs} over its way"
                )
                self._raised = (swing_legs, high)
                return hold
        return None

    def _room_step(self, prev: _Step, index: int, gait: Gait, params: GaitParams) -> _Step | None:
        """No foot can step, the stance itself at a limit (a front leg at its U3 cone on the stairs): the
        body moves by up to ROOM_MOVE_M along x, y and z to the pose, of the 26 around where it comes to
        rest, whose legs have the most room (the worst limit margin, each in units of its safety margin);
        None when the stance has room (ROOM_NEEDED), none has more or the move is not feasible."""
        hold = self._hold_step(prev, index, gait, params, params.step_period_s)
        rest = hold.body(hold.duration_s)[0]
        pitch = self._pitch_end(hold)[0]
        moves = np.array([m for m in itertools.product((-1.0, 0.0, 1.0), repeat=3)]) * ROOM_MOVE_M  # (27, 3)
        rot = yaw_rotation(float(rest[3])) @ rot_y(pitch)
        rots, stance = np.broadcast_to(rot, (27, 3, 3)), np.broadcast_to(self._feet_w, (27, N_LEGS, 3))
        feet = feet_in_leg_frames(self.geom, rest[:3] + moves, rots, stance)
        cfg = self.config
        needed = np.array([cfg.stroke_margin_m] * 3 + [math.radians(cfg.cone_margin_deg)] * 5)
        margins = limit_margins(leg_ik(feet, self.geom.leg)) / needed  # (27, 6, 8): 1 = at the safety margin
        room = margins.min(axis=(1, 2))
        here = int(np.flatnonzero(~moves.any(axis=1))[0])
        best = int(np.argmax(room))
        if room[here] >= ROOM_NEEDED or room[best] <= room[here] + 1e-6:
            return None
        step = self._hold_step(prev, index, gait, params, params.step_period_s, shift_m=moves[best])
        if self._check_walk(step)[0] is not None:
            return None
        worst = np.unravel_index(int(np.argmin(margins[here])), margins[here].shape)
        move = ", ".join(f"{a} {d * 100:+.0f} cm" for a, d in zip("xyz", moves[best], strict=True) if d)
        self._emit(prev.t_end_s, "stride", f"step {index}: body {move} for leg {worst[0] + 1} {LIMIT_NAMES[worst[1]]}")
        return step

    def _swing_to(
        self, leg: int, target_xy: Array, heading: Array, params: GaitParams, duration_s: float, apex: bool = False
    ) -> Trajectory:
        """A walking swing from where the foot stands to ``target_xy`` (moved off the map's holes along the
        heading, then off its edges) on the expected ground; with touch-down sensing it ends below it, to feel
        for it. With a map it lifts over its line (:meth:`_swing_over_line_m`), or with ``apex`` to a fixed
        apex."""
        start = self._feet_w[leg].copy()
        target_xy = self._off_edges(self._off_holes(target_xy, heading))
        ground = self._expected_ground_z(target_xy)
        target = np.array([*target_xy, ground - (self._landing_depth_m or 0.0)])
        if self._landing_depth_m is None:
            return SwingTrajectory(start, target, params.step_height_m, duration_s)
        over_line = None if apex else self._swing_over_line_m(start, target, params.step_height_m)
        if over_line is not None:
            return SwingTrajectory(start, target, params.step_height_m, duration_s, over_line_m=over_line)
        apex_z = self._swing_apex_z(start, target_xy, ground, params.step_height_m)
        return SwingTrajectory(start, target, params.step_height_m, duration_s, apex_z_m=apex_z)

    def _mend_swing(self, leg: int, aim_xy: Array, yaw: float, params: GaitParams, duration_s: float) -> Trajectory:
        """A mending swing off the stairs: to the foot's nominal place, planned as a walking step's is."""
        return self._swing_to(leg, aim_xy, np.array([math.cos(yaw), math.sin(yaw)]), params, duration_s)

    def _stairs_mend_swing(
        self, leg: int, aim_xy: Array, yaw: float, params: GaitParams, duration_s: float
    ) -> Trajectory | None:
        """A mending swing on the stairs: onto the tread's safe part; None when it would go back down a tread
        (a foot stepping back down one toppled the robot, measured)."""
        profile = self._stairs or FLAT
        cfg, r = self._stairs_config, self.geom.leg.foot_radius_m
        start = self._feet_w[leg].copy()
        target = foothold_on_stairs(profile, aim_xy, r, cfg.edge_margin_m, start[:2])
        walking = self._stairs_walking(profile, yaw)
        back = walking and (profile.along_m(target[:2]) - profile.along_m(start[:2])) * walking < 0.0
        if back and profile.tread_index(float(profile.along_m(target[:2]))) != profile.tread_index(
            float(profile.along_m(start[:2]))
        ):
            return None
        apex = swing_apex_m(profile, start, target, r, params.step_height_m)
        return SwingTrajectory(start, target, params.step_height_m, duration_s, apex_z_m=apex)

    # --- evaluation ---------------------------------------------------------------------
    def _evaluate(self, step: _Step, time_s: float) -> PlannedState:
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
