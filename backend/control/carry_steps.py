"""Carrying steps: the carrying planner's proposal (backend.control.carry) checked and committed."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from backend.control import step_checks
from backend.control.carry import CarrySegment
from backend.control.gaits import GaitParams
from backend.control.step import (
    CARRY_RETRY_S,
    BodyVelocity,
    Step,
)

if TYPE_CHECKING:
    from backend.control.planner import GaitPlanner


def carry_step(p: GaitPlanner, prev: Step, index: int) -> Step:
    """Carrying gaits: the carrying planner proposes the step, this planner checks it (stretching it
    when the screws are too slow, shortening a swing that cannot reach) and holds still otherwise."""
    req = p._request
    pos, vel, _ = p._body_end_state(prev)
    c, s = math.cos(pos[3]), math.sin(pos[3])
    v_xy = np.array([c * req.command.vx_mps - s * req.command.vy_mps, s * req.command.vx_mps + c * req.command.vy_mps])
    state = dict(time_s=prev.t_end_s, body_pos=pos, body_vel=vel, feet_w_m=p._feet_w, gait=req.gait)
    state |= dict(params=req.params, velocity_xy_mps=v_xy, ground_z_m=p._ground_z)
    longer, first_bad = p.config.max_step_stretch, None
    for stretch, scale in ((1.0, 1.0), (longer, 1.0), (longer, 0.6), (longer, 0.3), (longer, 0.0)):
        seg = p.carry.propose(**state, stretch=stretch, stride_scale=scale)
        if scale < 1.0 and (seg.kind not in ("swing", "shift") or not seg.held):
            break  # only a crawl's swing (its travel) or shift (its COG margin) can be shortened
        command = req.command if seg.kind in ("shift", "swing") else BodyVelocity()
        step = segment_step(seg, index, prev.t_end_s, req.params, seg.swing_legs, command)
        bad, ratio = step_checks.check(p, step)
        if bad is None and ratio <= 1.0 + 1e-9:
            if scale < 1.0:
                what = "swing shortened" if seg.kind == "swing" else "COG margin reduced"
                p._emit(prev.t_end_s, "stride", f"carry {what} ({scale:.0%}): {first_bad}")
            break
        first_bad = first_bad or bad or "screw speed"
    if bad is not None or ratio > 1.0 + 1e-9:
        p._emit(prev.t_end_s, "carry", f"carry {seg.kind} not feasible ({bad or 'screw speed'}): holding still")
        seg = p.carry.rest(pos, CARRY_RETRY_S, p.carry.carrying or req.gait)
        step = segment_step(seg, index, prev.t_end_s, req.params, frozenset(), BodyVelocity())
    if seg.gait != prev.gait:
        p._emit(prev.t_end_s, "gait", f"gait {prev.gait.value} -> {seg.gait.value}")
    if seg.message is not None:
        p._emit(prev.t_end_s, "carry", seg.message)
    p.carry.commit(seg, prev.t_end_s, step.body(step.duration_s)[0], p._feet_w)
    return step


def segment_step(
    seg: CarrySegment, index: int, t0_s: float, params: GaitParams, swing_legs: frozenset[int], command: BodyVelocity
) -> Step:
    """The carrying planner's segment as a planner step from ``t0_s``."""
    return Step(
        index, t0_s, seg.duration_s, seg.gait, params, swing_legs, seg.body, dict(seg.feet), command, held=seg.held
    )
