"""The planner's values: a planned step, its timing and feet, the request, the planner's constants.

A :class:`Step` is one swing of the rolling planner (backend.control.planner):
a body quintic over ``duration_s`` from ``t_start_s``, the swinging feet's
trajectories (the others stand where the previous step left them) and what
the step was planned for (gait, parameters, limited command). The planner's
modules take a step and return the next (planner, recovery, touchdown,
stairs_steps, carry_steps) or check one (step_checks); footholds answers
where a foot meets the ground. The tick only evaluates a step
(backend.control.plan_ahead).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from backend.control.gaits import DEFAULT_PARAMS, Gait, GaitParams, LegPhase
from backend.control.trajectory import Quintic, Trajectory
from backend.params import tunable, validate
from robot_model.rotations import Array

PARTIAL_REACHES = (0.6, 0.3)  # no stride fits: the swing feet move this fraction of the way to their footholds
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
class Step:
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
class Request:
    command: BodyVelocity = field(default_factory=BodyVelocity)
    gait: Gait = Gait.TRIPOD
    params: GaitParams = field(default_factory=lambda: DEFAULT_PARAMS[Gait.TRIPOD])
