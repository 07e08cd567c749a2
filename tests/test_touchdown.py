"""Touch-down sensing in the planner without physics: early touch-downs hold, late ones seek the ground."""

import numpy as np
import pytest

from backend.control.gaits import Gait, GaitParams, LegPhase
from backend.control.mapped_ground import MappedGround
from backend.control.planner import GaitPlanner
from backend.control.step import MAX_SEEK_DEPTH_M, BodyVelocity
from backend.perception.elevation import ElevationMap

DT = 0.002
DEPTH_M = 0.015
PARAMS = GaitParams(step_period_s=2.5)


@pytest.fixture
def planner(geom):
    p = GaitPlanner(geom)
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    feet = geom.nominal_feet_in_body * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m]
    p.request(BodyVelocity(0.1), Gait.TRIPOD, PARAMS)
    p.reset(0.0, p0, 0.0, feet)
    p.sense_touch_down(DEPTH_M)
    return p


def _advance(planner, t0, t1, contact):
    state = None
    for k in range(round(t0 / DT), round(t1 / DT)):
        state = planner.update(k * DT, contact(k * DT))
    return state


def test_touchdown_swing_reaches_below_expected_ground(planner, geom) -> None:
    state = _advance(planner, 0.0, 0.3, lambda t: (True,) * 6)
    swing_legs = [leg for leg in range(6) if state.phases[leg] is LegPhase.SWING]
    _, trajectory = planner.swing_plan(swing_legs[0])
    assert trajectory.end_w_m[2] == pytest.approx(geom.leg.foot_radius_m - DEPTH_M)
    assert not any(state.landing)  # rising: no touch-down expected yet


def test_touchdown_early_foot_holds_while_others_finish(planner, geom) -> None:
    state = _advance(planner, 0.0, 0.3, lambda t: (True,) * 6)
    t_start, _ = planner.swing_plan(0)
    swing_legs = [leg for leg in range(6) if state.phases[leg] is LegPhase.SWING]
    t_lowering = t_start + 0.8 * 2.5
    state = _advance(planner, 0.3, t_lowering, lambda t: (True,) * 6)
    assert state.landing[swing_legs[0]]
    brick_top = state.feet_w_m[swing_legs[0]].copy()
    assert brick_top[2] > geom.leg.foot_radius_m + 0.01  # still well above the expected ground
    assert planner.land(t_lowering, swing_legs[0], brick_top)
    events = planner.drain_events()
    assert [e.kind for e in events] == ["early"]
    state = planner.update(t_lowering + DT, (True,) * 6)
    assert state.phases[swing_legs[0]] is LegPhase.STANCE
    assert np.array_equal(state.feet_w_m[swing_legs[0]], brick_top)
    for other in swing_legs[1:]:
        assert state.phases[other] is LegPhase.SWING
    assert not planner.land(t_lowering + DT, swing_legs[0], brick_top)  # already down
    assert np.array_equal(planner.footholds_w_m[swing_legs[0]], brick_top)


def test_touchdown_late_feet_seek_until_contact(planner, geom) -> None:
    state = _advance(planner, 0.0, 0.3, lambda t: (True,) * 6)
    swing_legs = [leg for leg in range(6) if state.phases[leg] is LegPhase.SWING]
    t_start, swing = planner.swing_plan(swing_legs[0])
    t_end = t_start + swing.duration_s
    # land all but one swing foot on time; the last one finds nothing at the end of its swing
    state = _advance(planner, 0.3, t_end - 0.05, lambda t: (True,) * 6)
    late_leg = swing_legs[-1]
    for leg in swing_legs[:-1]:
        planner.land(t_end - 0.05, leg, state.feet_w_m[leg])
    no_contact = tuple(leg != late_leg for leg in range(6))
    state = _advance(planner, t_end - 0.05, t_end + 0.5, lambda t: no_contact)
    events = planner.drain_events()
    assert "late" in [e.kind for e in events]
    assert state.phases[late_leg] is LegPhase.SWING and state.landing[late_leg]
    assert sum(p is LegPhase.SWING for p in state.phases) == 1  # nobody else lifts meanwhile
    assert state.feet_w_m[late_leg, 2] < swing.end_w_m[2] - 0.002  # reaching on down
    assert np.linalg.norm(state.body_vel_w_mps) < 0.1
    planner.land(t_end + 0.5, late_leg, state.feet_w_m[late_leg])
    assert [e.kind for e in planner.drain_events()] == ["seek"]
    state = planner.update(t_end + 0.5 + DT, (True,) * 6)
    assert state.phases[late_leg] is LegPhase.STANCE  # the seek step ended: walking goes on
    assert sum(p is LegPhase.SWING for p in state.phases) == 3
    assert MAX_SEEK_DEPTH_M <= 0.165  # the legs' reach down from a nominal foothold


def test_touchdown_sensing_off_ignores_contact(geom) -> None:
    p = GaitPlanner(geom)
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    feet = geom.nominal_feet_in_body * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m]
    p.request(BodyVelocity(0.1), Gait.TRIPOD, PARAMS)
    p.reset(0.0, p0, 0.0, feet)
    state = _advance(p, 0.0, 6.0, lambda t: (False,) * 6)
    assert sum(s is LegPhase.SWING for s in state.phases) == 3
    assert all(e.kind not in ("late", "seek", "early") for e in p.drain_events())
    with pytest.raises(ValueError, match="landing depth"):
        p.sense_touch_down(float("nan"))


def test_touchdown_body_follows_the_local_ground(planner, geom) -> None:
    """Feet that touched down high raise the next step's body by the mean foothold height."""
    state = _advance(planner, 0.0, 0.3, lambda t: (True,) * 6)
    swing_legs = [leg for leg in range(6) if state.phases[leg] is LegPhase.SWING]
    t_start, swing = planner.swing_plan(swing_legs[0])
    t_land = t_start + 0.9 * swing.duration_s
    state = _advance(planner, 0.3, t_land, lambda t: (True,) * 6)
    for leg in swing_legs:
        planner.land(t_land, leg, state.feet_w_m[leg] * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m + 0.04])
    expected = PARAMS.body_height_m + np.mean(planner.footholds_w_m[:, 2]) - geom.leg.foot_radius_m
    assert expected == pytest.approx(PARAMS.body_height_m + 0.02)  # three of six feet 4 cm up
    t_next = t_start + swing.duration_s
    _advance(planner, t_land, t_next + DT, lambda t: (True,) * 6)
    _, next_swing = planner.swing_plan(next(leg for leg in range(6) if leg not in swing_legs))
    end = planner.update(t_next + next_swing.duration_s - DT, (True,) * 6)
    assert end.body_pos_w_m[2] == pytest.approx(expected, abs=1e-3)


def test_touchdown_on_a_mapped_slope_plans_on_it_and_pitches_beyond_the_deadband(geom) -> None:
    """Feet standing on a mapped 12 deg up-slope (+x): a swing aims at the slope (less the landing depth), the
    body is planned body-height above the footholds' plane under its centre, and pitched nose up by the slope
    beyond the 6 deg deadband; blind on the same footholds it stays level."""
    grade = np.tan(np.radians(12.0))
    p = GaitPlanner(geom)
    xy = geom.nominal_feet_in_body[:, :2]
    r = geom.leg.foot_radius_m
    feet = np.column_stack([xy, r + grade * xy[:, 0]])
    p.request(BodyVelocity(0.05), Gait.TRIPOD, PARAMS)
    p.reset(0.0, np.array([0.0, 0.0, geom.body.standing_height_m]), 0.0, feet)
    p.sense_touch_down(DEPTH_M)
    x = -2.0 + (np.arange(200) + 0.5) * 0.02
    ramp = ElevationMap((-2.0, -1.0), 0.02, np.tile(grade * x, (100, 1)), np.ones((100, 200), bool))
    p.set_ground_map(MappedGround.of(ramp, r))
    state = _advance(p, 0.0, 0.3, lambda t: (True,) * 6)
    for leg in [leg for leg in range(6) if state.phases[leg] is LegPhase.SWING]:
        _, swing = p.swing_plan(leg)
        end = swing.end_w_m
        assert end[2] == pytest.approx(r + grade * end[0] - DEPTH_M, abs=5e-3)  # 2 cm cells, 4 mm per cell
    body_end, _, _ = p._step.body(p._step.duration_s)
    assert body_end[2] == pytest.approx(PARAMS.body_height_m + grade * body_end[0], abs=1e-9)
    assert np.degrees(p.body_pitch_rad) == pytest.approx(-(12.0 - 6.0), abs=1e-6)
    blind = GaitPlanner(geom)
    blind.request(BodyVelocity(0.05), Gait.TRIPOD, PARAMS)
    blind.reset(0.0, np.array([0.0, 0.0, geom.body.standing_height_m]), 0.0, feet)
    blind.sense_touch_down(DEPTH_M)
    _advance(blind, 0.0, 0.3, lambda t: (True,) * 6)
    assert blind.body_pitch_rad == 0.0
