"""Plan-ahead in real MuJoCo: the tick evaluates steps planned beforehand and never plans or waits."""

import time
from dataclasses import replace

import numpy as np
import pytest

from backend.control.compliance import ComplianceConfig
from backend.control.controller import Command, Controller
from backend.control.gaits import Gait, GaitParams, LegPhase
from backend.control.plan_ahead import PlanAheadConfig
from backend.control.plan_worker import ProcessRunner, SyncRunner
from backend.control.planner import GaitPlanner
from backend.control.posture import PostureConfig
from backend.control.step import BodyVelocity
from backend.scenarios.common import has_fallen
from backend.world.sim import SimRobot

SLOW_PLAN_S = 0.2  # the injected planner's time per plan (worker process): late for 5 ticks, loaded or not


def _walk(geom, controller: Controller, seconds: float, command: Command, bias_m: float = 0.0):
    """Walk ``seconds`` (simulated); the body positions and events of every tick."""
    sim = SimRobot(geom)
    frame = sim.read()
    controller.reset(replace(frame, body_pos_w_m=frame.body_pos_w_m - [0.0, 0.0, bias_m]))
    bodies, events = [], []
    for _ in range(round(seconds / controller.control_dt_s)):
        actuators, tel = controller.step(frame, command)
        frame = sim.step(actuators)
        bodies.append(frame.body_pos_w_m.copy())
        events += [(e.kind, e.message) for e in tel.events]
    controller.close()
    return np.array(bodies), events


def _sensing(geom, **options) -> Controller:
    return Controller(geom, compliance_config=ComplianceConfig(), posture_config=PostureConfig(), **options)


def test_plan_ahead_without_latency_walks_exactly_as_planning_in_the_tick(geom) -> None:
    """With touch-down sensing and a floor 3 cm lower than the controller believes (every first swing ends
    in the air and seeks): plan-ahead with no latency gives the very walk of the planner run inside the
    tick (the controller given the bare GaitPlanner), to the last bit."""
    command = Command(0.1, gait=Gait.TRIPOD, params=GaitParams(step_period_s=2.0))
    ahead = _sensing(geom)
    in_tick = _sensing(geom)
    in_tick.planner = GaitPlanner(geom)  # type: ignore[assignment]  # the old path: plans inside update()
    in_tick.close = lambda: None  # type: ignore[method-assign]
    a, events_a = _walk(geom, ahead, 6.0, command, bias_m=0.03)
    b, events_b = _walk(geom, in_tick, 6.0, command, bias_m=0.03)
    assert any(kind == "seek" for kind, _ in events_a)  # the seek steps were planned ahead too
    assert a[-1, 0] > 0.1
    np.testing.assert_array_equal(a, b)
    assert events_a == events_b


def test_plan_ahead_with_latency_is_reproducible(geom) -> None:
    """Planning latency accounted in simulated time (plans used 5 ticks after they are asked for): the same
    run twice gives the same figures, and the robot walks."""
    command = Command(0.1, gait=Gait.TRIPOD)
    runs = [_walk(geom, _sensing(geom, planner_runner=SyncRunner(latency_ticks=5)), 2.0, command) for _ in range(2)]
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    assert runs[0][0][-1, 0] > 0.05


def test_plan_ahead_a_slow_planner_never_slows_the_tick_and_the_robot_holds_its_stance(geom, monkeypatch) -> None:
    """A planner process taking SLOW_PLAN_S (200 ms) per plan (busy in Python, injected): no plan runs inside
    ``Controller.step`` (the tick's replica of the planner is never asked to plan), each tick's own CPU time
    stays far below one plan's, and a step whose plan is late (the command changed 10 ms before the step's end) holds
    the stance: no foot moves, the body comes to rest over its feet, and walking resumes once the plan
    arrives. Wall time per tick is recorded too (on a loaded 2-core machine it carries the scheduler's
    preemptions, which no design of the tick removes)."""
    planned_in_tick = []
    for name in ("update", "_plan_step", "touch_down"):
        original = getattr(GaitPlanner, name)

        def spy(self, *args, _original=original, _name=name, **kwargs):
            planned_in_tick.append(_name)
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(GaitPlanner, name, spy)  # in this process only: the worker plans unwatched
    sim = SimRobot(geom)
    runner = ProcessRunner(delay_s=SLOW_PLAN_S)
    assert runner.wait_ready()
    controller = Controller(geom, planner_runner=runner)
    frame = sim.read()
    controller.reset(frame)
    planned_in_tick.clear()
    walk, faster = Command(0.1), Command(0.12)
    command, changed_at, hold_index, resumed = walk, None, None, False
    cpu_s, wall_s, hold, fell = [], [], [], False
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and not resumed:
            step = controller.planner.view._step
            ending = step.swings and step.t_end_s - controller.time_s < 0.01
            if changed_at is None and controller.time_s > 1.5 and ending:
                command, changed_at = faster, controller.time_s
            c0, w0 = time.thread_time(), time.perf_counter()
            actuators, tel = controller.step(frame, command)
            cpu_s.append(time.thread_time() - c0)
            wall_s.append(time.perf_counter() - w0)
            frame = sim.step(actuators)
            fell = fell or has_fallen(frame, geom)
            # A hold before the change (a plan late on a busy machine) is not the one this test makes.
            late = any(e.kind == "plan" and "holding the stance" in e.message for e in tel.events)
            if hold_index is None and changed_at is not None and late:
                hold_index = tel.step_index
            if hold_index is not None and tel.step_index == hold_index:
                hold.append((controller.plan.feet_w_m.copy(), tel))
            elif hold_index is not None:
                resumed = LegPhase.SWING in tel.leg_phase
            time.sleep(0.001)  # pace the loop near real time, so that 200 ms of planning is ~100 ticks
    finally:
        controller.close()
    assert not planned_in_tick
    assert not fell
    assert changed_at is not None and len(hold) > 10, "the changed command's plan should have been late"
    feet = np.array([f for f, _ in hold])
    assert np.ptp(feet, axis=0).max() == 0.0  # no foot moves while it holds
    assert all(phase is LegPhase.STANCE for _, tel in hold for phase in tel.leg_phase)
    assert all(all(tel.contact) and tel.stability.margin > 0.0 for _, tel in hold)
    body = np.array([tel.planned_body_pos_w_m for _, tel in hold])
    assert np.linalg.norm(body[-1] - body[-2]) < 1e-4  # at rest by the hold's end
    assert resumed  # and the plan came: walking goes on
    # A plan inside a tick would cost that tick at least SLOW_PLAN_S of CPU; the ticks' own CPU time (which the
    # scheduler's preemptions on a loaded machine do not inflate, unlike wall time) stays below half of it. (The
    # tick's cost itself is bench/ticks.py's to measure: here a page fault or a collection may cost a few ms.)
    assert max(cpu_s[1:]) < SLOW_PLAN_S / 2, f"tick CPU time max {max(cpu_s[1:]) * 1e3:.2f} ms"


def test_plan_ahead_a_dead_planner_process_leaves_the_robot_standing(geom) -> None:
    """The planner process dies mid-walk: the tick goes on, every boundary after holds the stance and says
    so, and the robot stays up."""
    sim = SimRobot(geom)
    runner = ProcessRunner()
    assert runner.wait_ready()
    controller = Controller(geom, planner_runner=runner)
    frame = sim.read()
    controller.reset(frame)
    events, fell = [], False
    try:
        for k in range(round(6.0 / controller.control_dt_s)):
            if k == round(1.0 / controller.control_dt_s):
                runner._process.kill()
            actuators, tel = controller.step(frame, Command(0.1))
            frame = sim.step(actuators)
            events += [e.message for e in tel.events if e.kind == "plan"]
            fell = fell or has_fallen(frame, geom)
    finally:
        controller.close()
    assert not fell
    assert not runner.alive
    assert any("the planner stopped" in m and "holding the stance" in m for m in events)
    assert len(events) == 1  # said once, not at every hold


def test_plan_ahead_no_plan_yet_holds_the_stance_from_the_start(geom) -> None:
    """No plan ever arrives in time (a planner 10 s behind, in simulated time): from the very first
    boundary the robot holds its stance, says so once, and stands."""
    sim = SimRobot(geom)
    controller = Controller(geom, planner_runner=SyncRunner(latency_ticks=5000))
    frame = sim.read()
    controller.reset(frame)
    events = []
    for _ in range(round(1.0 / controller.control_dt_s)):
        actuators, tel = controller.step(frame, Command(0.1))
        frame = sim.step(actuators)
        events += [e.message for e in tel.events if e.kind == "plan"]
        assert all(phase is LegPhase.STANCE for phase in tel.leg_phase)
    controller.close()
    assert len(events) == 1 and "not planned yet" in events[0] and "holding the stance" in events[0]
    assert not has_fallen(frame, geom) and abs(frame.body_pos_w_m[0]) < 0.01


def test_plan_ahead_a_planner_slower_than_a_hold_catches_up_and_the_robot_walks(geom) -> None:
    """Every plan 0.4 s late in simulated time, twice a hold of the stance (a starved planner process): each
    hold in a row lasts twice the one before, so the plan for a hold's end comes in time and the robot
    walks. With holds of a fixed length no plan would ever be taken up."""
    latency_s = 0.4
    controller = _sensing(geom, planner_runner=SyncRunner(latency_ticks=round(latency_s / 0.002)))
    bodies, events = _walk(geom, controller, 8.0, Command(0.1, gait=Gait.TRIPOD))
    plans = [message for kind, message in events if kind == "plan"]
    assert plans and all("not planned yet" in m for m in plans)
    assert bodies[-1, 0] > 0.1, bodies[-1]
    assert np.all(np.abs(bodies[:, 1]) < 0.05)


def test_plan_ahead_a_halt_overtaken_by_a_landing_foot_is_asked_again_and_the_body_stops(geom) -> None:
    """A halt asked mid-step (its plan 10 ms away) and, 4 ms later, a swing foot landing early: the plan
    comes on what was known before the landing, so it no longer holds. It is asked again on the landing,
    and the body comes to rest within the touch-down time, instead of the step running on at speed."""
    from backend.control.plan_ahead import PlanAhead
    from backend.control.step import TOUCH_DOWN_S

    ahead = PlanAhead(GaitPlanner(geom), SyncRunner(latency_ticks=5))
    feet = geom.nominal_feet_in_body * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m]
    ahead.reset(0.0, np.array([0.0, 0.0, geom.body.standing_height_m]), 0.0, feet)
    ahead.request(BodyVelocity(0.15), Gait.TRIPOD)
    k, state = 0, ahead.update(0.0)
    while not (state.step_index >= 2 and 0.3 < state.step_fraction < 0.5):
        k += 1
        state = ahead.update(k * 0.002)
    halted_at = k * 0.002
    ahead.request(BodyVelocity(), Gait.TRIPOD)
    assert ahead.touch_down(halted_at, "released")
    swinging = [leg for leg, phase in enumerate(state.phases) if phase is LegPhase.SWING]
    speeds, events = [], []
    for j in range(1, round(0.6 / 0.002)):
        t = halted_at + j * 0.002
        state = ahead.update(t)
        if j == 2:
            assert ahead.land(t, swinging[0], state.feet_w_m[swinging[0]])
        speeds.append((t - halted_at, float(np.linalg.norm(state.body_vel_w_mps[:2]))))
        events += [e.message for e in ahead.drain_events() if e.kind == "plan"]
    ahead.close()
    assert "touch-down re-plan overtaken: asked again" in events
    assert all(v < 0.01 for dt, v in speeds if dt > TOUCH_DOWN_S + 0.05), speeds[-1]


def _slow_planner_walk_to(geom, fraction: float):
    """A PlanAhead 100 ms late on every plan, walking tripod at 0.1 m/s until ``fraction`` of its fourth
    step; it and the time reached."""
    from backend.control.plan_ahead import PlanAhead

    ahead = PlanAhead(GaitPlanner(geom), SyncRunner(latency_ticks=50))
    feet = geom.nominal_feet_in_body * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m]
    ahead.reset(0.0, np.array([0.0, 0.0, geom.body.standing_height_m]), 0.0, feet)
    ahead.request(BodyVelocity(0.1), Gait.TRIPOD)
    k, state = 0, ahead.update(0.0)
    while not (state.step_index >= 3 and state.step_fraction >= fraction):
        k += 1
        state = ahead.update(k * 0.002)
    return ahead, k * 0.002


def test_plan_ahead_an_adaptation_touch_down_that_misses_its_step_is_not_carried_to_the_next(geom) -> None:
    """Late in a step, with a planner 100 ms late: an adaptation's touch-down (not a halt) is asked again
    with the same lead while its step lasts, and once the step ends the walk goes on (the next step is planned
    on the margin anew); a halt in the same place is asked further ahead and carried to the next step."""
    events = {}
    for halt in (False, True):
        ahead, t = _slow_planner_walk_to(geom, 0.97)
        ahead.touch_down(t, "predicted margin 0.05", halt=halt)
        seen = []
        for j in range(1, round(1.0 / 0.002)):
            ahead.update(t + j * 0.002)
            seen += [e.message for e in ahead.drain_events() if e.kind == "plan"]
        ahead.close()
        events[halt] = seen
    assert "touch-down re-plan carried to the next step" not in events[False], events[False]
    assert "touch-down re-plan carried to the next step" in events[True], events[True]


@pytest.mark.parametrize("fraction", [0.1, 0.3, 0.5, 0.7, 0.9])
def test_plan_ahead_a_halt_with_a_slow_planner_still_stops_the_body_within_a_second(geom, fraction) -> None:
    """A planner 100 ms late on every plan (a loaded machine): each halt's touch-down re-plan comes too late for
    its instant, so it is asked again further ahead (doubling the lead), and a halt whose step ends first is
    carried to the next step. The body comes to rest within 1 s wherever in the step the halt comes. (With
    the same lead for every retry the re-plan never came: the body walked on, 1.2-2 s or never at rest.)"""
    ahead, halted_at = _slow_planner_walk_to(geom, fraction)
    ahead.request(BodyVelocity(), Gait.TRIPOD)
    ahead.touch_down(halted_at, "released", halt=True)
    speeds = []
    for j in range(1, round(2.0 / 0.002)):
        state = ahead.update(halted_at + j * 0.002)
        speeds.append((j * 0.002, float(np.linalg.norm(state.body_vel_w_mps[:2]))))
    ahead.close()
    assert all(v < 0.01 for dt, v in speeds if dt > 1.0), max(v for dt, v in speeds if dt > 1.0)


def test_plan_ahead_refuses_bad_settings() -> None:
    with pytest.raises(ValueError, match="latency_ticks"):
        SyncRunner(latency_ticks=-1)
    with pytest.raises(ValueError, match="grace_s"):
        PlanAheadConfig(grace_s=1.0)


def test_plan_ahead_a_late_plan_while_carrying_keeps_the_load_held(geom) -> None:
    """The hold a late plan brings keeps a carried load held: the held feet stay fixed in the body (not
    put down as supports), the walking feet stand, and the carrying planner plans on from the hold."""
    p = GaitPlanner(geom)
    body = np.array([0.0, 0.0, geom.body.standing_height_m])
    p.reset(0.0, body, 0.0, geom.nominal_feet_in_body + body)
    p.request(BodyVelocity(), Gait.CARRY_TWO)
    t = 0.0
    while p.carry.carrying is None and t < 30.0:
        t += 0.002
        p.update(t)
    assert p.carry.carrying is Gait.CARRY_TWO
    step, held = p._step, p.carry.held_legs
    p.hold_at_boundary(None)
    hold = p._step
    assert hold.index == step.index + 1 and hold.t_start_s == step.t_end_s and hold.held == held
    start, end = p._evaluate(hold, hold.t_start_s), p._evaluate(hold, hold.t_end_s)
    assert all(start.phases[leg] is LegPhase.HELD for leg in held)
    for leg in held:  # fixed in the body
        np.testing.assert_allclose(
            end.feet_w_m[leg] - end.body_pos_w_m, start.feet_w_m[leg] - start.body_pos_w_m, atol=1e-9
        )
    walking = [leg for leg in range(6) if leg not in held]
    np.testing.assert_array_equal(start.feet_w_m[walking], end.feet_w_m[walking])
    p.request(BodyVelocity(0.05), Gait.CARRY_TWO)
    p.update(hold.t_end_s)
    assert p._step.index == hold.index + 1 and p.carry.carrying is Gait.CARRY_TWO
