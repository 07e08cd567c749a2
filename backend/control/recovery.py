"""The recovery ladder: what the planner tries, in turn, when no stride of the step fits.

``fallback_step`` walks the ladder (momentum only, partial reaches, a low step,
swings to a fixed apex, the body raised, one foot mending its place, the body
moved to give a leg room, the step skipped); each rung returns a step that
passed ``step_checks`` or None. Measured reasons for each rung are in
docs/performance.md.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from backend.control import footholds, stairs_steps, step_checks
from backend.control.feasibility import yaw_rotation
from backend.control.gaits import Gait, GaitParams
from backend.control.stairs import (
    FLAT,
    aim_foot_xy,
    foothold_on_stairs,
    swing_apex_m,
)
from backend.control.step import (
    HOLD_STEP_S,
    MEND_MIN_M,
    PARTIAL_REACHES,
    RAISE_STEPS_M,
    ROOM_MOVE_M,
    ROOM_NEEDED,
    SETTLE_SPEED_MPS,
    BodyVelocity,
    Step,
)
from backend.control.trajectory import SwingTrajectory, Trajectory
from robot_model.geometry import N_LEGS
from robot_model.kinematics import feet_in_leg_frames
from robot_model.leg import LIMIT_NAMES, leg_ik, limit_margins
from robot_model.rotations import Array, rot_y

if TYPE_CHECKING:
    from backend.control.planner import GaitPlanner


def fallback_step(
    p: GaitPlanner,
    prev: Step,
    index: int,
    gait: Gait,
    params: GaitParams,
    swing_legs: frozenset[int],
    duration_s: float,
    violation: str | None,
) -> Step:
    """No stride fits. In turn: keep only the body's momentum; swing the feet part of the way
    (PARTIAL_REACHES); a low step from the standing height (on a map also with its swings to a fixed apex);
    on a map, the body raised first (:func:`raise_step`); one foot far from its place steps alone
    (:func:`mend_step`); the body moves to give a leg room (:func:`room_step`); else skip the step and
    bring the body to its standing height (after a room step: keep the room). The runs behind each rung:
    docs/performance.md, "Planner rules and the runs behind them"."""

    t0, stairs = prev.t_end_s, stairs_steps.stairs_active(gait)
    best, bad, _ = p._walk_step(prev, index, gait, params, swing_legs, BodyVelocity(), duration_s)
    if bad is None:
        p._emit(t0, "stride", f"stride shortened to 0%: {violation or 'screw speed'}")
        return best
    if not stairs:
        for reach in PARTIAL_REACHES:
            partial, short, _ = p._walk_step(
                prev, index, gait, params, swing_legs, BodyVelocity(), duration_s, reach=reach
            )
            if short is None:
                p._emit(t0, "stride", f"partial step ({reach:.0%} of the way): {bad}")
                return partial
        low = replace(params, step_height_m=0.5 * params.step_height_m, body_height_m=p.geom.body.standing_height_m)
        best, bad, _ = p._walk_step(prev, index, gait, low, swing_legs, BodyVelocity(), duration_s)
        if bad is None:
            p._emit(t0, "stride", f"stride shortened to 0%: {violation or 'screw speed'}")
            return best
        if p._mapped and p._landing_depth_m is not None:
            # Last, the low step with its swings to a fixed apex: standing level on a uniform 12 deg
            # slope, every step over the line took leg 1's actuator 2 to its stroke end mid-swing and the
            # robot never took its first step; this one fits. (Tried first, before the stride was cut,
            # the apex changed other steps on bricks.laz: 2 of 5 starts crossed instead of 4.)
            apex, high, _ = p._walk_step(prev, index, gait, low, swing_legs, BodyVelocity(), duration_s, apex=True)
            if high is None:
                p._emit(t0, "stride", f"stride shortened to 0%, swings to a fixed apex: {bad}")
                return apex
        raise_ = raise_step(p, prev, index, gait, params, swing_legs, duration_s)
        if raise_ is not None:
            return raise_
    mend = mend_step(p, prev, index, gait, params, duration_s)
    if mend is not None:
        return mend
    room = room_step(p, prev, index, gait, params)
    if room is not None:
        p._tidying = p._made_room = True  # next, the feet far from their places step there first
        return room
    if stairs or p._made_room:
        # the room a room step made stays until a foot uses it: going back to the standing height undid a
        # "body z +3 cm" every other step on bricks.laz for 50 s (docs/performance.md)
        p._emit(t0, "stride", f"step {index} skipped: {bad}")
        return p._hold_step(prev, index, gait, params, params.step_period_s)
    p._emit(t0, "stride", f"step {index} skipped: {bad}; body back to standing height")
    pos = p._body_end_state(prev)[0]
    height = footholds.body_z(p, p.geom.body.standing_height_m, pos[:2])
    return p._hold_step(prev, index, gait, params, params.step_period_s, height_m=height)


def mend_step(p: GaitPlanner, prev: Step, index: int, gait: Gait, params: GaitParams, duration_s: float) -> Step | None:
    """No step of the cycle fits (a foot left far behind at a stroke end or cone limit makes every step
    infeasible): the body holds, and the foot furthest (at least MEND_MIN_M) from its place under the
    body steps there alone; None when no single foot's step fits. On the stairs its place is the
    stairs gait's aim, on the tread's safe part, and never back onto another tread."""
    stairs = stairs_steps.stairs_active(gait)
    hold = p._hold_step(prev, index, gait, params, duration_s)
    pos = hold.body(duration_s)[0]
    yaw = float(pos[3])
    if stairs:
        pitch = stairs_steps.pitch_end(hold)[0]  # where the hold comes to rest
        cfg = p._stairs_config
        shift = -cfg.descent_shift_m if p._stairs_down else cfg.support_shift_m
        aims = [aim_foot_xy(p.geom, leg, pos[:3], yaw, pitch, p._cog_body, shift) for leg in range(N_LEGS)]
    else:
        aims = list(p._nominal_places(pos[:2], yaw))
    behind = [float(np.linalg.norm(aims[leg] - p._feet_w[leg, :2])) for leg in range(N_LEGS)]
    for leg in sorted(range(N_LEGS), key=lambda k: -behind[k]):
        if behind[leg] < MEND_MIN_M:
            break
        for reach in (1.0, *PARTIAL_REACHES):  # part of the way: a foot far behind may not lift there
            aim = p._feet_w[leg, :2] + reach * (aims[leg] - p._feet_w[leg, :2])
            swing = (stairs_mend_swing if stairs else mend_swing)(p, leg, aim, yaw, params, duration_s)
            if swing is None:
                break
            candidate = replace(hold, swing_legs=frozenset({leg}), swings={leg: swing}, planned={})
            if step_checks.check_walk(p, candidate)[0] is None:  # (no support check on the stairs gait)
                way = "" if reach == 1.0 else f" ({reach:.0%} of the way)"
                p._emit(prev.t_end_s, "stride", f"step {index}: leg {leg + 1} steps alone to its place{way}")
                return candidate
    return None


def raise_step(
    p: GaitPlanner,
    prev: Step,
    index: int,
    gait: Gait,
    params: GaitParams,
    swing_legs: frozenset[int],
    duration_s: float,
) -> Step | None:
    """With a map, a step whose swings cannot lift over their way (a tall brick just ahead of a foot, the
    leg near its shortest on a low body): the body first rises by the least of RAISE_STEPS_M after which
    the step fits from there at that height, and that step comes next (``_raised``). None when no rise
    makes it fit."""
    if not p._mapped or p._landing_depth_m is None:
        return None
    for dz in RAISE_STEPS_M:
        duration = max(HOLD_STEP_S, 1.875 * dz / SETTLE_SPEED_MPS)  # quintic peak 1.875 d / T
        hold = p._hold_step(prev, index, gait, params, duration, shift_m=np.array([0.0, 0.0, dz]))
        if step_checks.check(p, hold)[0] is not None:
            return None
        high = replace(params, body_height_m=params.body_height_m + dz)
        if p._walk_step(hold, index + 1, gait, high, swing_legs, BodyVelocity(), duration_s)[1] is None:
            legs = ", ".join(str(leg + 1) for leg in sorted(swing_legs))
            p._emit(prev.t_end_s, "stride", f"step {index}: body up {dz * 100:.0f} cm to lift leg {legs} over its way")
            p._raised = (swing_legs, high)
            return hold
    return None


def room_step(p: GaitPlanner, prev: Step, index: int, gait: Gait, params: GaitParams) -> Step | None:
    """No foot can step, the stance itself at a limit (a front leg at its U3 cone on the stairs): the
    body moves by up to ROOM_MOVE_M along x, y and z to the pose, of the 26 around where it comes to
    rest, whose legs have the most room (the worst limit margin, each in units of its safety margin);
    None when the stance has room (ROOM_NEEDED), none has more or the move is not feasible."""
    hold = p._hold_step(prev, index, gait, params, params.step_period_s)
    rest = hold.body(hold.duration_s)[0]
    pitch = stairs_steps.pitch_end(hold)[0]
    moves = np.array([m for m in itertools.product((-1.0, 0.0, 1.0), repeat=3)]) * ROOM_MOVE_M  # (27, 3)
    rot = yaw_rotation(float(rest[3])) @ rot_y(pitch)
    rots, stance = np.broadcast_to(rot, (27, 3, 3)), np.broadcast_to(p._feet_w, (27, N_LEGS, 3))
    feet = feet_in_leg_frames(p.geom, rest[:3] + moves, rots, stance)
    cfg = p.config
    needed = np.array([cfg.stroke_margin_m] * 3 + [math.radians(cfg.cone_margin_deg)] * 5)
    margins = limit_margins(leg_ik(feet, p.geom.leg)) / needed  # (27, 6, 8): 1 = at the safety margin
    room = margins.min(axis=(1, 2))
    here = int(np.flatnonzero(~moves.any(axis=1))[0])
    best = int(np.argmax(room))
    if room[here] >= ROOM_NEEDED or room[best] <= room[here] + 1e-6:
        return None
    step = p._hold_step(prev, index, gait, params, params.step_period_s, shift_m=moves[best])
    if step_checks.check_walk(p, step)[0] is not None:
        return None
    worst = np.unravel_index(int(np.argmin(margins[here])), margins[here].shape)
    move = ", ".join(f"{a} {d * 100:+.0f} cm" for a, d in zip("xyz", moves[best], strict=True) if d)
    p._emit(prev.t_end_s, "stride", f"step {index}: body {move} for leg {worst[0] + 1} {LIMIT_NAMES[worst[1]]}")
    return step


def mend_swing(
    p: GaitPlanner, leg: int, aim_xy: Array, yaw: float, params: GaitParams, duration_s: float
) -> Trajectory:
    """A mending swing off the stairs: to the foot's nominal place, planned as a walking step's is."""
    return p._swing_to(leg, aim_xy, np.array([math.cos(yaw), math.sin(yaw)]), params, duration_s)


def stairs_mend_swing(
    p: GaitPlanner, leg: int, aim_xy: Array, yaw: float, params: GaitParams, duration_s: float
) -> Trajectory | None:
    """A mending swing on the stairs: onto the tread's safe part; None when it would go back down a tread
    (a foot stepping back down one toppled the robot, measured)."""
    profile = p._stairs or FLAT
    cfg, r = p._stairs_config, p.geom.leg.foot_radius_m
    start = p._feet_w[leg].copy()
    target = foothold_on_stairs(profile, aim_xy, r, cfg.edge_margin_m, start[:2])
    walking = stairs_steps.stairs_walking(p, profile, yaw)
    back = walking and (profile.along_m(target[:2]) - profile.along_m(start[:2])) * walking < 0.0
    if back and profile.tread_index(float(profile.along_m(target[:2]))) != profile.tread_index(
        float(profile.along_m(start[:2]))
    ):
        return None
    apex = swing_apex_m(profile, start, target, r, params.step_height_m)
    return SwingTrajectory(start, target, params.step_height_m, duration_s, apex_z_m=apex)
