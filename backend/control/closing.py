"""Standing still: closing the stance when stopped, and settling the body once it is closed.

A stopped robot steps its feet back to their nominal places (``off_nominal``),
the gait's swing sets in turn (backend.control.planner), then stands
(``settle_step``). A closing step lifts the gait's swing set only where the
feet it leaves down keep eq (25) at SAFE_CLOSING_MARGIN or more for the body
at rest; else it lifts one foot, of those still to close, the one whose lift
leaves the widest margin (after a halt the body can stand near an edge of the
support a swing set would leave, and the adapter took that lift-off for a
push: docs/performance.md).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from backend.control import footholds, step_checks
from backend.control.feasibility import yaw_rotation
from backend.control.gaits import Gait, GaitParams
from backend.control.stability import convex_hull, margin, reference_margins
from backend.control.step import HOLD_STEP_S, SETTLE_SPEED_MPS, Step
from robot_model.geometry import N_LEGS
from robot_model.kernels import cog_world_of_feet
from robot_model.rotations import Array

if TYPE_CHECKING:
    from backend.control.planner import GaitPlanner

# Eq (25) of the body at rest over the feet a closing step leaves down, as planned: below this a closing step
# lifts one foot. Measured after halts with compliance on, a planned 0.56 was 0.37 measured and 0.25 predicted
# at the lift-off (the adapter acts below 0.25); 0.66 stayed clear.
SAFE_CLOSING_MARGIN = 0.7


def off_nominal(p: GaitPlanner, body_xy: Array, yaw: float) -> frozenset[int]:
    """Feet further than ``stand_tolerance_m`` (x-y) from their nominal place under the body."""
    nominal = p._nominal_places(body_xy, yaw)
    off = np.linalg.norm(p._feet_w[:, :2] - nominal, axis=1) >= p.config.stand_tolerance_m
    return frozenset(np.flatnonzero(off).tolist())


def settle_step(p: GaitPlanner, prev: Step, index: int, gait: Gait, params: GaitParams) -> Step | None:
    """Standing: no foot moves, the body moves to its planned height (the footholds or the height
    asked for changed) no faster than SETTLE_SPEED_MPS. None when the workspace does not allow it."""
    pos, _, _ = p._body_end_state(prev)
    height = footholds.body_z(p, params.body_height_m, pos[:2])
    duration = max(HOLD_STEP_S, 1.875 * abs(height - pos[2]) / SETTLE_SPEED_MPS)  # quintic peak 1.875 d / T
    step = p._hold_step(prev, index, gait, params, duration, height_m=height)
    if duration > HOLD_STEP_S and step_checks.check(p, step)[0] is not None:
        return None
    return step


def support_margin(p: GaitPlanner, body: Array, lifted: frozenset[int]) -> float:
    """Eq (25) of the COG of the robot at rest at ``body`` (x, y, z, yaw; planner frame) over the feet not in
    ``lifted``, with H of that support pattern; 0 below three feet."""
    legs = frozenset(range(N_LEGS)) - lifted
    if len(legs) < 3:
        return 0.0
    rot = yaw_rotation(float(body[3]))
    try:
        cog_xy = cog_world_of_feet(p.geom, body[:3], rot, p._feet_w)[:2]
    except ValueError:  # a foot out of reach: the body's own point stands for the COG
        cog_xy = np.asarray(body[:2], dtype=float)
    reference = reference_margins(p.geom)[sum(1 << leg for leg in legs)]
    return margin(cog_xy, convex_hull(p._feet_w[sorted(legs), :2]), reference)


def closing_legs(p: GaitPlanner, body: Array, swing_set: frozenset[int]) -> frozenset[int]:
    """The feet a closing step with the body at rest at ``body`` lifts: the gait's ``swing_set`` when the
    support it leaves keeps SAFE_CLOSING_MARGIN, else the one foot, of those off their places and not yet
    closed, whose lift leaves the widest margin. ``swing_set`` when every foot is closed."""
    open_legs = off_nominal(p, body[:2], float(body[3])) - p._closed
    if not open_legs or support_margin(p, body, swing_set) >= SAFE_CLOSING_MARGIN:
        return swing_set
    best = max(sorted(open_legs), key=lambda leg: support_margin(p, body, frozenset({leg})))
    return frozenset({best})
