"""Step feasibility: a candidate step against the leg workspace, the screw speed and its support.

``check`` samples the step (backend.control.feasibility); ``check_walk`` adds
the support polygon of the feet that stand through it and, on a map, the feet
it leaves behind. Each returns the first violated limit as a sentence (None:
feasible) and the worst actuator speed over the screw speed.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from backend.control import stairs_steps
from backend.control.feasibility import check_motion
from backend.control.gaits import PHASE_TABLES, Gait, GaitParams
from backend.control.stability import convex_hull, edge_distances
from backend.control.step import (
    LIFT_SUPPORT_MIN_M,
    MAX_BEHIND_M,
    SUPPORT_MARGIN_M,
    BodyVelocity,
    Step,
)
from robot_model.geometry import N_LEGS

if TYPE_CHECKING:
    from backend.control.planner import GaitPlanner


def check(p: GaitPlanner, step: Step) -> tuple[str | None, float]:
    """(violated limit or None, worst actuator speed / screw speed) over samples of the step."""
    cfg = p.config
    return check_motion(
        p.geom,
        step.body,
        step.swings,
        p._feet_w,
        step.duration_s,
        samples=cfg.samples_per_step,
        stroke_margin_m=cfg.stroke_margin_m,
        cone_margin_deg=cfg.cone_margin_deg,
        pitch=step.pitch,
    )


def check_walk(p: GaitPlanner, step: Step) -> tuple[str | None, float]:
    """:func:`check` of a walking step, with its support (:func:`support_violation`) and, on a map, the feet
    it leaves behind (:func:`behind_violation`) as limits too."""
    violation, speed_ratio = check(p, step)
    return violation or support_violation(p, step) or behind_violation(p, step), speed_ratio


def behind_violation(p: GaitPlanner, step: Step) -> str | None:
    """With a map: why a walking step would carry the body so far that a standing foot ends more than
    MAX_BEHIND_M behind its place under the body (along the heading), further behind than it started; or
    None. Not near stairs the map shows (the stairs gait brings every foot to its place first). Why both
    rules: docs/performance.md, "Planner rules and the runs behind them"."""
    if not p._mapped or p._stairs is not None:
        return None
    stance = [leg for leg in range(N_LEGS) if leg not in step.swings]
    behind = []
    for t in (0.0, step.duration_s):
        pos = step.body(t)[0]
        heading = np.array([math.cos(float(pos[3])), math.sin(float(pos[3]))])
        places = p._nominal_places(pos[:2], float(pos[3]))[stance]
        behind.append((places - p._feet_w[stance, :2]) @ heading)
    worse = (behind[1] > MAX_BEHIND_M) & (behind[1] > behind[0] + 1e-9)
    if not worse.any():
        return None
    k = int(np.argmax(np.where(worse, behind[1], -np.inf)))
    return f"leg {stance[k] + 1} {behind[1][k]:.2f} m behind its place"


def support_violation(p: GaitPlanner, step: Step) -> str | None:
    """Why a walking step would carry the body too near the edge of the feet that stand through it, or
    None: its ground projection must keep SUPPORT_MARGIN_M from every edge at the step's middle and end,
    or where it starts nearer, get no nearer; and no foot lifts with it nearer than LIFT_SUPPORT_MIN_M at
    the start (docs/performance.md, "Planner rules and the runs behind them")."""
    stance = [leg for leg in range(N_LEGS) if leg not in step.swings]
    if len(stance) < 3 or stairs_steps.stairs_active(step.gait):
        return None
    hull = convex_hull(p._feet_w[stance, :2])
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


def limit_command(p: GaitPlanner, command: BodyVelocity, gait: Gait, params: GaitParams, time_s: float) -> BodyVelocity:
    """Scale the command so that no foot's stance travel exceeds the stride limit."""
    stance_s = PHASE_TABLES[gait].stance_steps * params.step_period_s
    v = np.array([command.vx_mps, command.vy_mps])
    w = command.yaw_rate_rad_s
    travel = v + w * np.column_stack([-p._nominal_xy[:, 1], p._nominal_xy[:, 0]])  # v + w x r
    worst = float(np.linalg.norm(travel, axis=1).max()) * stance_s
    if worst <= params.stride_limit_m:
        p._last_message.pop("clamped", None)
        return command
    k = params.stride_limit_m / worst
    p._emit(
        time_s,
        "clamped",
        f"command limited to {k:.0%} ({gait.value}: stride {worst:.2f} m exceeds {params.stride_limit_m:.2f} m)",
    )
    return command.scaled(k)
