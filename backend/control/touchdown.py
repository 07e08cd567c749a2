"""Touch-down handling: a swing foot that lands, a step interrupted, a step's end and late feet.

``land`` makes a swing foot a support where it touched; ``touch_down`` re-plans
the current step so that swinging feet land now (optionally stepping into a
push); ``finish_step`` commits a step's footholds and reports late feet;
``seek_step`` reaches late feet down for the ground; ``hold_at_boundary`` is
what the tick does when the next step's plan is late (backend.control.plan_ahead).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from backend.control import carry_steps, footholds, stairs_steps, step_checks
from backend.control.stairs import (
    FLAT,
    foothold_on_stairs,
)
from backend.control.step import (
    EARLY_TOLERANCE_M,
    HOLD_STEP_S,
    SEEK_DEPTHS_M,
    SEEK_PEAK_SPEED_MPS,
    TOUCH_DOWN_S,
    BodyVelocity,
    PlannerEvent,
    Step,
)
from backend.control.trajectory import HoldTrajectory, LandingTrajectory, Quintic, SwingTrajectory, Trajectory
from robot_model.geometry import N_LEGS
from robot_model.rotations import Array

if TYPE_CHECKING:
    from backend.control.planner import GaitPlanner


def move_supports(p: GaitPlanner, dz_w_m: Array) -> None:
    """Move the supports' footholds (feet standing or held where they touched down) by ``dz_w_m`` (6,)
    in z: the compliance block's stance load offsets, handed over when it stops, so that the feet's
    commands do not jump (a foot that reached down to its share of the load stays there)."""
    dz = np.asarray(dz_w_m, dtype=float)
    swings = {} if p._step is None else p._step.swings
    for leg in range(N_LEGS):
        if leg not in swings:
            p._feet_w[leg, 2] += dz[leg]
        elif isinstance(swings[leg], HoldTrajectory):
            swings[leg] = HoldTrajectory(swings[leg].end_w_m + np.array([0.0, 0.0, dz[leg]]))


def land(p: GaitPlanner, time_s: float, leg: int, foot_w_m: Array) -> bool:
    """A swing foot has touched down at ``foot_w_m`` (its actual position, planner frame): from now it
    holds there and supports. Ends a seek step once its last seeking foot is down. False if not swinging."""
    step = p._step
    if step is None or leg not in step.swings or isinstance(step.swings[leg], HoldTrajectory):
        return False
    foot = np.array(foot_w_m, dtype=float)
    height = float(foot[2] - footholds.expected_ground_z(p, foot[:2]))
    step.swings[leg] = HoldTrajectory(foot)
    if height > EARLY_TOLERANCE_M:
        p._events.append(PlannerEvent(time_s, "early", f"leg {leg + 1} touched down {height:.3f} m early"))
    elif step.seeking:
        p._events.append(PlannerEvent(time_s, "seek", f"leg {leg + 1} touched down {-height:.3f} m low"))
    if step.seeking and all(isinstance(s, HoldTrajectory) for s in step.swings.values()):
        step.duration_s = max(time_s - step.t_start_s, 1e-6)  # the next step starts now
    return True


REST_SPEED_MPS = 0.01  # a body slower than this, planned to stop, needs no halt


def wants_touch_down(step: Step | None, time_s: float, step_out: bool, halt: bool) -> bool:
    """Whether :func:`touch_down` has anything to do in ``step`` at ``time_s``: a foot in mid-swing to put
    down, landing feet to aim once into a push (``step_out``), or for a ``halt`` a body that its step does not
    bring to rest within TOUCH_DOWN_S (all feet already down: landed early by touch-down sensing, the body
    would walk on to the step's end and the next step slow it over a whole period, 0.15 m at 0.16 m/s). Never
    while carrying or seeking (a seek step's body comes to rest already)."""
    if step is None or step.held:
        return False
    flying = [s for s in step.swings.values() if not isinstance(s, HoldTrajectory)]
    if any(isinstance(s, SwingTrajectory) for s in flying):
        return True
    if flying and step_out and not step.stepped_out:
        return True
    if not halt or step.seeking:
        return False
    _, end_vel, _ = step.body(step.duration_s)
    if float(np.abs(end_vel).max()) > 1e-6:
        return True
    _, vel, _ = step.body(time_s - step.t_start_s)
    return step.t_end_s > time_s + TOUCH_DOWN_S and float(np.hypot(*vel[:2])) >= REST_SPEED_MPS


def touch_down(
    p: GaitPlanner,
    time_s: float,
    reason: str,
    body_height_m: float | None = None,
    step_out_w_m: Array | None = None,
    *,
    halt: bool = False,
) -> bool:
    """Interrupt the current step now: swing feet land where they are (moved by ``step_out_w_m``,
    world x-y, as far as the workspace allows: a step into the push widens the support), and the
    body comes to rest, no higher than ``body_height_m`` (a lower body shortens the lever of a push).

    Feet already landing are re-aimed once when a step-out is asked for. A ``halt`` (the operator's stop)
    brings the body to rest within TOUCH_DOWN_S with no foot in the air too. The next step is planned as
    usual (with whatever gait is then requested). Returns False when there is nothing to do
    (:func:`wants_touch_down`).
    """
    step = p._step
    if step is None or not wants_touch_down(step, time_s, step_out_w_m is not None, halt):
        return False
    landing = not any(isinstance(s, SwingTrajectory) for s in step.swings.values())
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
    for scale in (1.0, 0.5, 0.0):  # the largest step-out whose landing is reachable
        landings: dict[int, Trajectory] = dict(held)
        for leg, (foot, foot_vel) in current.items():
            target_xy = foot[:2] + scale * step_out
            target = np.array([*target_xy, footholds.expected_ground_z(p, target_xy)])
            if stairs_steps.stairs_active(step.gait):  # on a tread's safe part, not straight down onto a nosing
                cfg, r = p._stairs_config, p.geom.leg.foot_radius_m
                lift_off = p._feet_w[leg][:2]
                target = foothold_on_stairs(p._stairs or FLAT, target[:2], r, cfg.edge_margin_m, lift_off)
            landings[leg] = LandingTrajectory(foot, foot_vel, target, TOUCH_DOWN_S)
        candidate = Step(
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
            pitch=stairs_steps.pitch_to(step, None, TOUCH_DOWN_S) if step.pitch is not None else None,
        )
        if scale == 0.0 or step_checks.check(p, candidate)[0] is None:
            break
    if landing and current and not candidate.stepped_out and not halt:
        return False  # no reachable step-out: let the landing run on
    legs = ", ".join(str(leg + 1) for leg in sorted(landings))
    moved = f", stepping {np.hypot(*step_out) * scale:.2f} m into the push" if scale > 0.0 and step_out.any() else ""
    done = f"legs {legs} put down{moved}" if current else "all feet down, the body brought to rest"
    p._emit(time_s, "touchdown", f"{done}: {reason}")
    p._step = candidate
    return True


def hold_at_boundary(p: GaitPlanner, contact: tuple[bool, ...] | None, duration_s: float = HOLD_STEP_S) -> None:
    """The next step's plan is not ready at the current step's end (backend.control.plan_ahead): finish
    the step with ``contact`` and hold the stance for ``duration_s`` (no foot moves, the body comes to rest);
    the step after is planned from the hold. Late feet stand where their swings ended meanwhile. Carrying,
    the held feet stay fixed in the body (the carrying planner's rest, committed to it)."""
    step = p._step
    if step is None:
        raise RuntimeError("GaitPlanner.hold_at_boundary before reset")
    p._contact = contact
    finish_step(p, step)
    if p._map is not None:
        p._map_calibrated = p._map.calibrate(p.footholds_w_m)
    carrying = p.carry.carrying
    if carrying is None:
        p._step = p._hold_step(step, step.index + 1, step.gait, step.params, duration_s)
        return
    pos, vel, _ = step.body(step.duration_s)
    end = pos + 0.5 * vel * duration_s  # a quintic stop covers v T / 2
    seg = p.carry.rest(end, duration_s, carrying, from_vel=vel, from_pos=pos)
    p._step = carry_steps.segment_step(seg, step.index + 1, step.t_end_s, step.params, frozenset(), BodyVelocity())
    p.carry.commit(seg, step.t_end_s, end, p._feet_w)


def finish_step(p: GaitPlanner, step: Step) -> tuple[frozenset[int], frozenset[int]]:
    """Commit the step's footholds; returns the feet that should have touched down but did not and, on a
    map in the gaits that stand on four feet or more, the supports that bear no load (on
    bricks.laz two rear feet hung clear of the bricks as planned supports, and a front foot lifted over
    the three that carried the robot). A foot whose seek found no ground is not sent down again until it
    touches or swings."""
    late = set()
    sensing = p._landing_depth_m is not None and p._contact is not None
    if sensing:
        assert p._contact is not None
        p._ungrounded -= {leg for leg in range(N_LEGS) if p._contact[leg]}
    for leg, swing in step.swings.items():
        p._feet_w[leg] = swing.end_w_m
        if isinstance(swing, SwingTrajectory | HoldTrajectory):  # an interrupted swing still owes its step
            p._last_swing[leg] = step.index
            p._ungrounded.discard(leg)
        if sensing and not isinstance(swing, HoldTrajectory) and leg not in step.held and not p._contact[leg]:
            late.add(leg)
    if step.seeking and late:  # reached as deep as it may: support where it is
        legs = ", ".join(str(leg + 1) for leg in sorted(late))
        p._emit(step.t_end_s, "late", f"legs {legs} found no ground within reach: support where they are")
        p._ungrounded |= late
        return frozenset(), frozenset()
    lost: frozenset[int] = frozenset()
    if sensing and p._mapped and len(step.swing_legs) <= 2 and not step.held:  # four or more stand
        assert p._contact is not None
        standing = {leg for leg in range(N_LEGS) if leg not in step.swings}
        lost = frozenset(leg for leg in standing if not p._contact[leg]) - p._ungrounded
    return frozenset(late), lost


def seek_step(p: GaitPlanner, prev: Step, late: frozenset[int], lost: frozenset[int] = frozenset()) -> Step:
    """Late touch-down: the body comes to rest and the late feet (and the supports that bear no load,
    ``lost``) reach on down, as deep as the workspace allows (at most MAX_SEEK_DEPTH_M), until they touch
    (``land``) or reach the bottom."""
    index = prev.index + 1
    late = late | lost
    for depth in SEEK_DEPTHS_M:
        duration = 1.875 * depth / SEEK_PEAK_SPEED_MPS  # rest-to-rest quintic peak speed 1.875 d / T
        hold = p._hold_step(prev, index, prev.gait, prev.params, duration)
        swings: dict[int, Trajectory] = {}
        for leg in late:
            start = p._feet_w[leg].copy()
            swings[leg] = LandingTrajectory(start, np.zeros(3), start - [0.0, 0.0, depth], duration)
        candidate = replace(hold, swing_legs=frozenset(late), swings=swings, seeking=True, planned={})
        if step_checks.check(p, candidate)[0] is None:
            for leg in sorted(late):
                why = "bears no load" if leg in lost else "not down at the end of its swing"
                message = f"leg {leg + 1} {why}: reaching down up to {depth:.2f} m"
                p._events.append(PlannerEvent(prev.t_end_s, "late", message))
            return candidate
    p._emit(prev.t_end_s, "late", "late feet cannot reach lower: support where they are")
    return p._plan_step(prev)
