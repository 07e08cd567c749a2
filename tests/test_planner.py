"""Planner and joint motion calculator without physics: workspace, rolling re-planning, rates."""

import math

import numpy as np
import pytest

from backend.control import footholds, recovery, step_checks
from backend.control.gaits import PHASE_TABLES, Gait, LegPhase
from backend.control.joint_motion import JointMotionCalculator
from backend.control.planner import GaitPlanner
from backend.control.stability import convex_hull, edge_distances
from backend.control.step import SUPPORT_MARGIN_M, BodyVelocity, advance_pose
from robot_model.kinematics import body_ik
from robot_model.leg import limit_margins

DT = 0.002


@pytest.fixture
def planner(geom):
    p = GaitPlanner(geom)
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    feet = geom.nominal_feet_in_body * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m]
    p.reset(0.0, p0, 0.0, feet)
    return p


def _run(planner, t_start, t_end, every=5):
    states = []
    for k in range(round(t_start / DT), round(t_end / DT)):
        state = planner.update(k * DT)
        if k % every == 0:
            states.append(state)
    return states


def _margins(geom, states):
    p0 = np.array([s.body_pos_w_m for s in states])
    rot = np.array([s.body_rot_w for s in states])
    feet = np.array([s.feet_w_m for s in states])
    from robot_model.kinematics import feet_in_leg_frames
    from robot_model.leg import leg_ik

    return limit_margins(leg_ik(feet_in_leg_frames(geom, p0, rot, feet), geom.leg))


def test_planner_never_plans_outside_workspace_for_random_commands(geom, planner, rng):
    """Property test: random (often impossible) commands and gaits, changed every 1.3 s."""
    t = 0.0
    gaits = list(Gait)
    for _ in range(14):
        command = BodyVelocity(*rng.uniform([-0.4, -0.4, -0.6], [0.4, 0.4, 0.6]))
        planner.request(command, gaits[rng.integers(len(gaits))])
        states = _run(planner, t, t + 1.3)
        t += 1.3
        assert _margins(geom, states).min() >= 0.0


def test_planner_new_command_waits_for_step_boundary(planner):
    planner.request(BodyVelocity(0.1))
    first = planner.update(0.3)
    assert first.command == BodyVelocity(0.1)
    boundary = first.step_index
    planner.request(BodyVelocity(0.0, 0.1))
    t = 0.3
    while True:
        t += DT
        state = planner.update(t)
        if state.step_index != boundary:
            break
        assert state.command == BodyVelocity(0.1)
    assert state.command == BodyVelocity(0.0, 0.1)


def test_planner_body_motion_is_continuous_across_boundaries(planner):
    planner.request(BodyVelocity(0.15, 0.05, 0.1))
    states = _run(planner, 0.0, 8.0, every=1)
    pos = np.array([s.body_pos_w_m for s in states])
    vel = np.array([s.body_vel_w_mps for s in states])
    feet = np.array([s.feet_w_m for s in states])
    np.testing.assert_allclose(np.diff(pos, axis=0) / DT, 0.5 * (vel[1:] + vel[:-1]), atol=2e-4)
    assert np.abs(np.diff(vel, axis=0)).max() < 1e-3  # no velocity jump at a re-plan
    assert np.abs(np.diff(feet, axis=0)).max() < 0.002  # feet move smoothly, none teleports


def test_planner_tripod_swings_alternate_groups(planner):
    planner.request(BodyVelocity(0.1), Gait.TRIPOD)
    states = _run(planner, 0.0, 4.0, every=1)
    swinging = {frozenset(i for i, p in enumerate(s.phases) if p is LegPhase.SWING) for s in states}
    assert swinging == {frozenset(), frozenset({0, 2, 4}), frozenset({1, 3, 5})}


def test_planner_stands_still_without_command(planner, geom):
    states = _run(planner, 0.0, 3.0, every=10)
    assert all(p is LegPhase.STANCE for s in states for p in s.phases)
    np.testing.assert_allclose(states[-1].body_pos_w_m, [0, 0, geom.body.standing_height_m], atol=1e-12)


def test_planner_limits_fast_command_with_event(planner, geom):
    planner.request(BodyVelocity(0.5), Gait.TRIPOD)
    states = _run(planner, 0.0, 2.5)
    assert states[-1].command.vx_mps < 0.5
    stance = PHASE_TABLES[Gait.TRIPOD].stance_steps * 1.7
    assert states[-1].command.vx_mps * stance == pytest.approx(0.32, rel=1e-6)
    assert any(e.kind == "clamped" for e in planner.drain_events())


def test_planner_gait_change_happens_at_boundary_with_event(planner):
    planner.request(BodyVelocity(0.08), Gait.TRIPOD)
    _run(planner, 0.0, 2.0)
    planner.request(BodyVelocity(0.08), Gait.QUADRUPED)
    states = _run(planner, 2.0, 6.0, every=1)
    assert states[-1].gait is Gait.QUADRUPED
    events = planner.drain_events()
    assert any(e.kind == "gait" and "tripod -> quadruped" in e.message for e in events)


def test_advance_pose_arc():
    xy, yaw = advance_pose(np.zeros(2), 0.0, BodyVelocity(0.1, 0.0, np.pi / 2), 1.0)
    np.testing.assert_allclose(xy, [0.1 / (np.pi / 2), 0.1 / (np.pi / 2)], atol=1e-12)
    assert yaw == pytest.approx(np.pi / 2)


def test_joint_motion_rates_match_derivative_of_setpoints(geom, planner):
    """Eq (3)/(7): the rate set-points equal the time derivative of the position set-points."""
    planner.request(BodyVelocity(0.12, -0.04, 0.1))
    calc = JointMotionCalculator(geom)
    states = _run(planner, 0.0, 5.0, every=1)
    q = np.array([calc.update(s).q_ref_m for s in states])
    qd = np.array([calc.update(s).qd_ref_mps for s in states])
    numeric = (q[2:] - q[:-2]) / (2 * DT)
    np.testing.assert_allclose(qd[1:-1], numeric, atol=2e-4)


def test_joint_motion_matches_ik(geom, planner):
    planner.request(BodyVelocity(0.1))
    state = _run(planner, 0.0, 1.0)[-1]
    targets = JointMotionCalculator(geom).update(state)
    expected = body_ik(geom, state.body_pos_w_m, state.body_rot_w, state.feet_w_m).q_m
    np.testing.assert_allclose(targets.q_ref_m, expected, atol=1e-15)
    assert not targets.clipped


@pytest.mark.parametrize("new_gait", [Gait.QUADRUPED, Gait.ONE_BY_ONE])
@pytest.mark.parametrize("switch_s", [3.5, 4.3, 6.0])
def test_planner_gait_change_first_swings_keep_body_inside_support(planner, new_gait, switch_s):
    """Switching gait mid-walk, the new gait's first swings leave the body's projection inside the
    polygon of the feet that stay down (which stand where the old gait left them, off nominal): the
    transition's step order is chosen for it (the table's order from the stalest legs put the body
    within 2 cm of an edge)."""
    planner.request(BodyVelocity(0.12), Gait.TRIPOD)
    _run(planner, 0.0, switch_s)
    planner.request(BodyVelocity(0.12), new_gait)
    worst = np.inf
    for state in _run(planner, switch_s, switch_s + 8.0, every=10):
        if state.gait is not new_gait or LegPhase.SWING not in state.phases:
            continue
        support = [leg for leg, p in enumerate(state.phases) if p is LegPhase.STANCE]
        hull = convex_hull(state.feet_w_m[support, :2])
        worst = min(worst, float(edge_distances(state.body_pos_w_m[:2], hull).min()))
    assert worst >= 0.05


def test_planner_lifts_no_foot_with_the_body_outside_the_feet_left(geom):
    """A foot may not lift while the body stands nearer than LIFT_SUPPORT_MIN_M to the edge of the feet left,
    even where the step gets it no nearer: among the bricks a front foot lifted with the body 4 mm outside
    the five feet left, and the robot tipped over it."""
    from dataclasses import replace

    from backend.control.step import LIFT_SUPPORT_MIN_M
    from backend.control.trajectory import HoldTrajectory

    feet = geom.nominal_feet_in_body * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m]
    p = GaitPlanner(geom)
    p.request(BodyVelocity(), Gait.ONE_BY_ONE)
    p.reset(0.0, np.array([0.0, 0.0, geom.body.standing_height_m]), 0.0, feet)
    hold = p._step

    def inside_by(target_m):  # legs 2-6 moved forward until the body is target_m inside them
        lo, hi = 0.0, 1.0
        for _ in range(50):
            dx = 0.5 * (lo + hi)
            inside = float(edge_distances(np.zeros(2), convex_hull(feet[1:, :2] + [dx, 0.0])).min())
            lo, hi = (dx, hi) if inside > target_m else (lo, dx)
        p._feet_w[1:, 0] = feet[1:, 0] + hi
        assert float(edge_distances(np.zeros(2), convex_hull(p._feet_w[1:, :2])).min()) == pytest.approx(target_m)

    lift = replace(hold, swings={0: HoldTrajectory(feet[0] + [0.0, 0.0, 0.05])})
    for refused in (-0.004, 0.5 * LIFT_SUPPORT_MIN_M):
        inside_by(refused)
        assert "as a foot lifts" in step_checks.support_violation(p, lift)
    inside_by(1.5 * LIFT_SUPPORT_MIN_M)
    assert step_checks.support_violation(p, lift) is None
    assert step_checks.support_violation(p, hold) is None


def test_planner_does_not_walk_the_body_over_feet_left_behind(geom):
    """The front pair left 35 cm behind its nominal place (it could not step, say): walking on at 0.15 m/s, the
    planner shortens the strides so that the body stays 5 cm inside the feet that stand through each step
    (SUPPORT_MARGIN_M) at its middle and end, and says so; without the check the first step ends with the
    body 3 cm outside them."""
    feet = geom.nominal_feet_in_body * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m]
    feet[:2, 0] -= 0.35
    p = GaitPlanner(geom)
    p.request(BodyVelocity(0.15), Gait.TRIPOD)
    p.reset(0.0, np.array([0.0, 0.0, geom.body.standing_height_m]), 0.0, feet)
    checked = 0
    for k in range(round(3.4 / DT)):
        p.update(k * DT)
        step = p._step
        if step is not None and step.index > checked and step.swings:
            checked = step.index
            stance = [leg for leg in range(6) if leg not in step.swings]
            hull = convex_hull(p._feet_w[stance, :2])
            d = [float(edge_distances(step.body(f * step.duration_s)[0][:2], hull).min()) for f in (0.0, 0.5, 1.0)]
            assert min(d[1:]) >= min(SUPPORT_MARGIN_M, d[0]) - 1e-9
    assert checked >= 2
    assert any("support's edge" in e.message for e in p.drain_events())


def test_planner_a_foot_left_behind_steps_alone_when_its_tripod_cannot_step(geom):
    """Foot 1 stands on a 14 cm block (too short a leg to lift any higher) and foot 5, of the same tripod,
    0.3 m behind its place: the tripod {1, 3, 5} cannot step (foot 1's stroke), so rather than skip the
    step and leave foot 5 behind, the body holds and foot 5 steps alone to its place, every planned
    instant inside the workspace. (Without it the step was skipped, "leg 1 actuator 2 stroke", and foot 5
    stayed 0.3 m behind.)"""
    feet = geom.nominal_feet_in_body + np.array([0.0, 0.0, geom.body.standing_height_m])
    feet[0, 2] += 0.14
    feet[4, 0] -= 0.3
    p = GaitPlanner(geom)
    p.reset(0.0, np.array([0.0, 0.0, geom.body.standing_height_m]), 0.0, feet)
    p.request(BodyVelocity(), Gait.TRIPOD)
    messages = []
    for k in range(round(8.0 / DT)):
        state = p.update(k * DT)
        pose = body_ik(geom, state.body_pos_w_m, state.body_rot_w, state.feet_w_m)
        assert limit_margins(pose).min() > 0.0
        messages += [e.message for e in p.drain_events() if e.kind == "stride"]
    assert messages[0] == "step 1: leg 5 steps alone to its place"
    assert not any("skipped" in m for m in messages)
    assert abs(p.footholds_w_m[4, 0] - geom.nominal_feet_in_body[4, 0]) < 0.01


def test_planner_move_supports_moves_standing_and_held_feet_only(geom):
    """The compliance block's load offsets handed over: standing feet and a foot held where it touched
    down move by their offset in z; a foot still swinging keeps its trajectory."""
    feet = geom.nominal_feet_in_body * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m]
    p = GaitPlanner(geom)
    p.sense_touch_down(0.015)
    p.reset(0.0, np.array([0.0, 0.0, geom.body.standing_height_m]), 0.0, feet)
    p.request(BodyVelocity(0.1), Gait.TRIPOD)
    t = 0.0
    while not p._step or not p._step.swings:
        t += DT
        p.update(t)
    swinging = sorted(p._step.swings)
    held = swinging[0]
    assert p.land(t, held, p.update(t).feet_w_m[held])
    before = p.update(t)
    dz = np.linspace(-0.02, 0.03, 6)
    p.move_supports(dz)
    after = p.update(t)
    moved = np.array([leg not in swinging or leg == held for leg in range(6)])
    np.testing.assert_allclose(after.feet_w_m[:, 2] - before.feet_w_m[:, 2], np.where(moved, dz, 0.0), atol=1e-12)
    np.testing.assert_allclose(after.feet_w_m[:, :2], before.feet_w_m[:, :2], atol=1e-12)


def test_planner_room_step_moves_the_body_toward_a_leg_at_its_stroke_end(geom):
    """Foot 4 stands 18 cm down a hole, its actuator 1 within 2 safety margins of full stroke: of the 26
    moves of 3 cm around the body, the one that gives the legs most room goes down and toward foot 4
    (rear right), and it leaves leg 4 more stroke than it had; a stance with room gets no move."""
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    feet = geom.nominal_feet_in_body + p0
    p = GaitPlanner(geom)
    p.reset(0.0, p0, 0.0, feet)
    assert recovery.room_step(p, p._step, 1, Gait.TRIPOD, p._request.params) is None
    feet[3, 2] -= 0.18
    p.reset(0.0, p0, 0.0, feet)
    before = limit_margins(body_ik(geom, p0, np.eye(3), feet))
    step = recovery.room_step(p, p._step, 1, Gait.TRIPOD, p._request.params)
    end = step.body(step.duration_s)[0]
    np.testing.assert_allclose(end[:3] - p0, [-0.03, -0.03, -0.03], atol=1e-12)
    after = limit_margins(body_ik(geom, end[:3], np.eye(3), feet))
    assert after[3, 0] > before[3, 0] + 0.02
    assert after.min() > before.min()
    assert [e.message for e in p.drain_events()] == [
        "step 1: body x -3 cm, y -3 cm, z -3 cm for leg 4 actuator 1 stroke"
    ]


def test_planner_a_skip_after_a_room_step_keeps_the_room(geom, monkeypatch):
    """After a room step (body 3 cm down toward a foot in a hole) and nothing fits, the skipped step holds
    the body where the room step put it; other skips bring it back to its standing height. (Going back
    undid the room step every other step on bricks.laz, for 50 s.)"""
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    feet = geom.nominal_feet_in_body + p0
    feet[3, 2] -= 0.18
    p = GaitPlanner(geom)
    p.reset(0.0, p0, 0.0, feet)
    params = p._request.params
    tripod = PHASE_TABLES[Gait.TRIPOD].steps[0]
    check = step_checks.check_walk  # no foot's step fits; a body move may
    stuck = ("leg 4 actuator 1 stroke", math.inf)
    monkeypatch.setattr(step_checks, "check_walk", lambda q, step: stuck if step.swings else check(q, step))
    room = recovery.fallback_step(p, p._step, 1, Gait.TRIPOD, params, tripod, 1.7, "leg 4 actuator 1 stroke")
    assert room.body(room.duration_s)[0][2] == pytest.approx(p0[2] - 0.03)
    monkeypatch.setattr(recovery, "room_step", lambda *args: None)  # and no more room to make
    kept = recovery.fallback_step(p, room, 2, Gait.TRIPOD, params, tripod, 1.7, "leg 4 actuator 1 stroke")
    assert kept.body(kept.duration_s)[0][2] == pytest.approx(p0[2] - 0.03) and not kept.swings
    p._made_room = False
    back = recovery.fallback_step(p, room, 2, Gait.TRIPOD, params, tripod, 1.7, "leg 4 actuator 1 stroke")
    assert back.body(back.duration_s)[0][2] == pytest.approx(
        footholds.body_z(p, geom.body.standing_height_m, np.zeros(2))
    )
    messages = [e.message for e in p.drain_events()]
    assert "step 2 skipped: leg 4 actuator 1 stroke" in messages
    assert "step 2 skipped: leg 4 actuator 1 stroke; body back to standing height" in messages
