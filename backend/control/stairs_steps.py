"""Stairs steps (``Gait.STAIRS``): footholds on the treads' safe parts, body height and pitch from the treads.

Built on backend.control.stairs (the tread profile's geometry); the pitch
helpers give the body's rpy pitch quintic of any step (None: level).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from backend.control.gaits import PHASE_TABLES, Gait, GaitParams
from backend.control.stairs import (
    FLAT,
    StairProfile,
    aim_foot_xy,
    body_pose_on_stairs,
    descending,
    foothold_on_stairs,
    swing_apex_m,
    swing_legs_for,
)
from backend.control.step import (
    MAX_LOOKAHEAD_M,
    BodyVelocity,
    Step,
    advance_pose,
)
from backend.control.trajectory import Quintic, SwingTrajectory, Trajectory

if TYPE_CHECKING:
    from backend.control.planner import GaitPlanner


def stairs_active(gait: Gait) -> bool:
    return gait is Gait.STAIRS


def pitch_end(step: Step) -> tuple[float, float, float]:
    if step.pitch is None:
        return 0.0, 0.0, 0.0
    p, v, a = step.pitch(step.duration_s)
    return float(p[0]), float(v[0]), float(a[0])


def pitch_to(prev: Step, pitch_rad: float | None, duration_s: float) -> Quintic | None:
    """Pitch from the end of ``prev`` to rest at ``pitch_rad`` (None: coast to rest where it goes);
    None when the body is and stays level."""
    p0, v, a = pitch_end(prev)
    end = p0 + 0.5 * v * duration_s if pitch_rad is None else pitch_rad
    if prev.pitch is None and end == 0.0:
        return None
    return Quintic.through([p0], [v], [a], [end], [0.0], [0.0], duration_s)


def stairs_walking(p: GaitPlanner, profile: StairProfile, yaw_rad: float) -> float:
    """The way the operator walks along the stairs: +1, -1, or 0 (standing, turning). From the request:
    a step's own command is zero when its stride was shortened to nothing at the reach."""
    heading = math.cos(yaw_rad - profile.heading_rad)
    return float(np.sign(p._request.command.vx_mps * heading)) if abs(heading) > 0.5 else 0.0


def make_stairs_step(
    p: GaitPlanner,
    prev: Step,
    index: int,
    params: GaitParams,
    swing_legs: frozenset[int],
    command: BodyVelocity,
    duration_s: float,
) -> Step:
    """A stairs step: x, y, yaw as a walking step; hip-plane z and pitch from the tread profile, swing
    feet onto the treads' safe parts, apexes clearing the highest tread on the way."""
    profile = p._stairs or FLAT
    cfg, r = p._stairs_config, p.geom.leg.foot_radius_m
    pos0, vel0, acc0 = p._body_end_state(prev)
    rear_reach = float(np.abs(p._nominal_xy[:, 0]).max()) + cfg.edge_margin_m
    cycle_step = (
        PHASE_TABLES[Gait.STAIRS].steps.index(swing_legs) if swing_legs in PHASE_TABLES[Gait.STAIRS].steps else 0
    )
    if cycle_step == 0:  # up or down changes only between cycles: every leg swings once in each
        p._stairs_down = descending(profile, pos0[:2], float(pos0[3]), rear_reach)
    down = p._stairs_down
    swing_legs = swing_legs_for(cycle_step, down)
    step = p._make_step(prev, index, Gait.STAIRS, params, swing_legs, command, duration_s, stairs=False)
    pos1, vel1, _ = step.body(duration_s)
    stance_s = PHASE_TABLES[Gait.STAIRS].stance_steps * params.step_period_s
    mid_xy, mid_yaw = advance_pose(pos1[:2], pos1[3], command, 0.5 * stance_s)
    lookahead = math.copysign(0.5 * profile.min_run_m, command.vx_mps) if command.vx_mps else 0.0
    lookahead = min(max(lookahead, -MAX_LOOKAHEAD_M), MAX_LOOKAHEAD_M)
    mid_z, mid_pitch = body_pose_on_stairs(
        profile, p.geom, mid_xy, mid_yaw, params.body_height_m, cfg.pitch_gain, lookahead
    )
    swings: dict[int, Trajectory] = {}
    walking = stairs_walking(p, profile, float(pos0[3]))
    for leg in swing_legs:
        shift = -cfg.descent_shift_m if down else cfg.support_shift_m
        aim = aim_foot_xy(p.geom, leg, np.array([*mid_xy, mid_z]), mid_yaw, mid_pitch, p._cog_body, shift)
        start = p._feet_w[leg].copy()
        if walking and (profile.along_m(aim) - profile.along_m(start[:2])) * walking < 0.0:
            # the body lags (a stride shortened at the reach): a foot that would step back, perhaps down a
            # tread, stays instead (measured on stairs.ply: the middle pair stepped down while the front
            # pair swung, and the robot toppled forward onto them)
            aim = start[:2]
        target = foothold_on_stairs(profile, aim, r, cfg.edge_margin_m, start[:2])
        apex = swing_apex_m(profile, start, target, r, params.step_height_m)
        swings[leg] = SwingTrajectory(start, target, params.step_height_m, duration_s, apex_z_m=apex)
    pos1[2], pitch1 = body_pose_on_stairs(
        profile, p.geom, pos1[:2], float(pos1[3]), params.body_height_m, cfg.pitch_gain, lookahead
    )
    body = Quintic.through(pos0, vel0, acc0, pos1, vel1, np.zeros(4), duration_s)
    return replace(step, body=body, swings=swings, planned={}, pitch=pitch_to(prev, pitch1, duration_s))
