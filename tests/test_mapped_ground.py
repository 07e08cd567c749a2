"""Footholds from the map: foot-sphere heights over a known box, the map-to-planner calibration, frame shift,
unknown cells, swing-path obstacles; and the planner's footholds and apexes planned on it, off holes and edges,
its supports that bear no load sent down, its body raised before a swing that cannot lift over its way, and no
foot left far behind."""

import numpy as np
import pytest

from backend.control import footholds, step_checks
from backend.control.footholds import EDGE_OFFSETS as _EDGE_OFFSETS
from backend.control.gaits import DEFAULT_PARAMS, PHASE_TABLES, Gait
from backend.control.mapped_ground import MAX_CALIBRATION_M, MappedGround
from backend.control.planner import GaitPlanner
from backend.control.step import (
    EDGE_MARGIN_M,
    EDGE_STEP_M,
    HOLD_STEP_S,
    HOLE_MARGIN_M,
    MAX_BEHIND_M,
    MAX_EDGE_SHIFT_M,
    RAISE_STEPS_M,
    SWING_CLEARANCE_M,
    BodyVelocity,
)
from backend.perception.elevation import ElevationMap
from robot_model.geometry import REFERENCE

R = REFERENCE.leg.foot_radius_m
RES = 0.02
SCAN_OFFSET_M = 0.01  # the scan's ground stands this far above the planner's z = 0 ground
BOX_TOP_M = 0.07
BOX_X_M = (0.40, 0.75)  # a box across the whole map in y


def _map(hole: bool = False) -> ElevationMap:
    x = -2.0 + (np.arange(200) + 0.5) * RES
    heights = np.tile(np.where((x >= BOX_X_M[0]) & (x < BOX_X_M[1]), BOX_TOP_M, 0.0), (100, 1)) + SCAN_OFFSET_M
    if hole:
        heights[:, (x > 1.0) & (x < 1.2)] = np.nan
    return ElevationMap((-2.0, -1.0), RES, heights, np.isfinite(heights))


def _feet_on_floor(geom) -> np.ndarray:
    return geom.nominal_feet_in_body * [1, 1, 0] + [-0.35, 0.0, R]


def test_mapped_ground_calibrates_to_the_footholds_and_finds_the_box(geom) -> None:
    ground = MappedGround.of(_map(), R)
    assert ground.calibrate(_feet_on_floor(geom))
    assert ground.offset_m == pytest.approx(-SCAN_OFFSET_M)
    z = ground.foot_z(np.array([[0.0, 0.0], [0.5, 0.0], [0.385, 0.0], [0.35, 0.0]]))
    # floor; box top; 1.5 cm before the box the ring (0.7 r = 2.8 cm) already rests on it; 5 cm before: floor
    assert z == pytest.approx([R, BOX_TOP_M + R, BOX_TOP_M + R, R], abs=1e-12)
    assert ground.path_top_z(np.array([0.0, 0.0]), np.array([1.0, 0.0])) == pytest.approx(BOX_TOP_M + R)
    assert ground.path_top_z(np.array([0.0, 0.0]), np.array([0.3, 0.0])) == pytest.approx(R)


def test_mapped_ground_shift_and_unknown_cells(geom) -> None:
    ground = MappedGround.of(_map(hole=True), R)
    ground.shift_xy_m = np.array([0.25, 0.0])  # the planner's frame drifted 25 cm ahead of the world's
    assert ground.calibrate(_feet_on_floor(geom) + np.array([0.25, 0.0, 0.0]))
    assert ground.foot_z(np.array([0.75, 0.0]))[0] == pytest.approx(BOX_TOP_M + R)  # world x = 0.5: the box
    assert np.isnan(ground.foot_z(np.array([1.35, 0.0]))[0])  # over the hole
    assert np.isnan(ground.foot_z(np.array([9.0, 0.0]))[0])  # off the map


def test_mapped_ground_refuses_a_jump_in_calibration_and_follows_a_drift(geom) -> None:
    ground = MappedGround.of(_map(), R)
    assert not ground.calibrate(_feet_on_floor(geom) + np.array([0.0, 0.0, MAX_CALIBRATION_M + 0.05]))  # map 6 cm off
    assert ground.offset_m == 0.0
    assert not ground.calibrate(_feet_on_floor(geom) + np.array([10.0, 0.0, 0.0]))  # no foothold on the map
    for drift in (0.04, 0.08, 0.12):  # the planner's frame creeping up 4 cm a step: followed
        assert ground.calibrate(_feet_on_floor(geom) + np.array([0.0, 0.0, drift]))
        assert ground.offset_m == pytest.approx(drift - SCAN_OFFSET_M)


def test_mapped_ground_footholds_and_apexes_follow_the_map(geom) -> None:
    """With a map and touch-down sensing, a foothold on the box is planned on the box top, one on the floor on
    the floor (the map calibrated to the footholds: its 1 cm offset taken out), and a swing's apex clears
    the box on its way by SWING_CLEARANCE_M; blind, the planner expects the flat floor everywhere."""
    depth = 0.015
    mapped, blind = GaitPlanner(geom), GaitPlanner(geom)
    for p in (mapped, blind):
        p.reset(0.0, np.array([-0.35, 0.0, geom.body.standing_height_m]), 0.0, _feet_on_floor(geom))
        p.sense_touch_down(depth)
    mapped.set_ground_map(MappedGround.of(_map(), R))
    on_box, floor = np.array([0.55, 0.3]), np.array([0.2, 0.3])
    assert footholds.expected_ground_z(mapped, on_box) == pytest.approx(BOX_TOP_M + R, abs=1e-12)
    assert footholds.expected_ground_z(mapped, floor) == pytest.approx(R, abs=1e-12)
    assert footholds.expected_ground_z(blind, on_box) == pytest.approx(R)
    start = _feet_on_floor(geom)[0]
    beyond = np.array([0.9, start[1]])  # a swing across the box onto the floor behind it
    apex = footholds.swing_apex_z(mapped, start, beyond, R, 0.05)
    assert apex == pytest.approx(BOX_TOP_M + R + SWING_CLEARANCE_M, abs=1e-12)
    assert footholds.swing_apex_z(blind, start, beyond, R, 0.05) == pytest.approx(R + 0.05)


def test_mapped_ground_footholds_step_off_a_trench_the_map_shows(geom) -> None:
    """A 0.5 m deep trench across the way (x in [0.9, 1.15)): a foothold planned in it moves along the heading to
    the nearer rim, at least the foot radius plus HOLE_MARGIN_M clear of the edge; footholds on solid ground
    and blind planners keep theirs."""
    x = -2.0 + (np.arange(200) + 0.5) * RES
    heights = np.tile(np.where((x >= 0.9) & (x < 1.15), -0.5, 0.0), (100, 1))
    trench = ElevationMap((-2.0, -1.0), RES, heights, np.ones(heights.shape, bool))
    mapped, blind = GaitPlanner(geom), GaitPlanner(geom)
    for p in (mapped, blind):
        p.reset(0.0, np.array([-0.35, 0.0, geom.body.standing_height_m]), 0.0, _feet_on_floor(geom))
        p.sense_touch_down(0.015)
    mapped.set_ground_map(MappedGround.of(trench, R))
    heading = np.array([1.0, 0.0])
    for inside, rim in ((0.95, 0.9), (1.1, 1.15)):
        moved = footholds.off_holes(mapped, np.array([inside, 0.2]), heading)
        assert moved[1] == pytest.approx(0.2)
        clear = R + HOLE_MARGIN_M
        assert abs(moved[0] - rim) >= clear - RES  # the map's cells: within one of the exact clearance
        assert abs(moved[0] - rim) <= clear + 2 * RES  # the nearer rim, not the far one
        assert not footholds.over_hole(mapped, moved)
    solid = np.array([0.5, 0.2])
    assert footholds.off_holes(mapped, solid, heading) is solid
    assert footholds.off_holes(blind, np.array([1.0, 0.2]), heading)[0] == 1.0


def test_mapped_ground_a_support_that_bears_no_load_reaches_down_once(geom) -> None:
    """On a map, a standing foot that bears no load at a step's end (the ground fell away under it, or the
    body tilted off it) reaches down for the ground like a late swing, before another foot lifts; one that
    found none within reach is not sent down again until it touches or swings. Blind, it is left alone."""
    dt, hanging = 0.002, 3
    mapped, blind = GaitPlanner(geom), GaitPlanner(geom)
    for p in (mapped, blind):
        p.request(BodyVelocity(), Gait.ONE_BY_ONE)
        p.reset(0.0, np.array([-0.35, 0.0, geom.body.standing_height_m]), 0.0, _feet_on_floor(geom))
        p.sense_touch_down(0.015)
    mapped.set_ground_map(MappedGround.of(_map(), R))
    contact = tuple(leg != hanging for leg in range(6))

    def run(p, t0, t1, contact):
        for k in range(round(t0 / dt), round(t1 / dt)):
            p.update(k * dt, contact)

    run(mapped, 0.0, HOLD_STEP_S + dt, contact)
    run(blind, 0.0, HOLD_STEP_S + dt, contact)
    step = mapped._step
    assert step.seeking and set(step.swings) == {hanging}
    assert step.swings[hanging].end_w_m[2] < _feet_on_floor(geom)[hanging, 2] - 0.1  # down, as far as it may
    assert any(f"leg {hanging + 1} bears no load" in e.message for e in mapped.drain_events())
    assert not blind._step.seeking and not blind._step.swings

    run(mapped, HOLD_STEP_S + dt, step.t_end_s + dt, contact)  # the seek ends without touching: support there
    assert any("found no ground" in e.message for e in mapped.drain_events())
    run(mapped, step.t_end_s + dt, step.t_end_s + 3 * HOLD_STEP_S, contact)
    assert not mapped._step.seeking  # not sent down again

    t = mapped._step.t_end_s + dt
    run(mapped, t - dt, t + dt, (True,) * 6)  # it touched: a later loss is sought again
    t = mapped._step.t_end_s + dt
    run(mapped, t - dt, t + dt, contact)
    assert mapped._step.seeking and set(mapped._step.swings) == {hanging}


def test_mapped_ground_footholds_step_off_a_box_edge(geom) -> None:
    """A foothold planned on the 7 cm box's edge moves to the nearest spot, at most MAX_EDGE_SHIFT_M away, where
    the map under the foot and EDGE_MARGIN_M around it is even (a ball foot on an edge slides off as it loads);
    footholds on the box top or the floor, and blind planners, keep theirs."""
    mapped, blind = GaitPlanner(geom), GaitPlanner(geom)
    for p in (mapped, blind):
        p.reset(0.0, np.array([-0.35, 0.0, geom.body.standing_height_m]), 0.0, _feet_on_floor(geom))
        p.sense_touch_down(0.015)
    mapped.set_ground_map(MappedGround.of(_map(), R))
    ground, radius = mapped._map, R + EDGE_MARGIN_M
    for edge_x in BOX_X_M:
        planned = np.array([edge_x + 0.005, 0.2])
        assert ground.height_range(planned, radius)[0] == pytest.approx(BOX_TOP_M)
        moved = footholds.off_edges(mapped, planned)
        shift = float(np.hypot(*(moved - planned)))
        assert 0.0 < shift <= MAX_EDGE_SHIFT_M + 1e-12
        assert ground.height_range(moved, radius)[0] <= EDGE_STEP_M
        nearer = planned + _EDGE_OFFSETS[np.hypot(*_EDGE_OFFSETS.T) < shift - 1e-9]
        assert (ground.height_range(nearer, radius) > EDGE_STEP_M).all()  # none nearer is even
    planned = np.array([BOX_X_M[0] + 0.005, 0.2])
    swing = mapped._swing_to(0, planned, np.array([1.0, 0.0]), DEFAULT_PARAMS[Gait.ONE_BY_ONE], 1.0)
    assert swing.end_w_m[:2] == pytest.approx(footholds.off_edges(mapped, planned))  # the swings land there
    for even in (np.array([0.575, 0.2]), np.array([0.0, 0.2])):  # the box top's middle; the floor
        assert footholds.off_edges(mapped, even) is even
    assert footholds.off_edges(blind, np.array([BOX_X_M[0], 0.2]))[0] == BOX_X_M[0]


def test_mapped_ground_the_body_rises_before_a_swing_that_cannot_lift_over_its_way(geom) -> None:
    """Leg 1 stands 0.25 m behind its place, a 10 cm box just ahead of it under every foothold it could take:
    from the walking height its leg is too near its shortest to lift over the box, at any stride or reach. The
    body first rises (the least of RAISE_STEPS_M that lets the step fit), then leg 1 steps onto the box from
    the raised height. Blind, the planner knows no box and plans no rise."""
    top = 0.10
    x = -2.0 + (np.arange(200) + 0.5) * RES
    y = -1.0 + (np.arange(100) + 0.5) * RES
    heights = np.zeros((100, 200))
    heights[np.ix_(y > 0.2, (x >= -0.05) & (x < 0.45))] = top  # on the left, 3 cm ahead of leg 1's foot
    box = ElevationMap((-2.0, -1.0), RES, heights, np.ones(heights.shape, bool))
    feet = _feet_on_floor(geom)
    feet[0, 0] -= 0.25
    height = geom.body.standing_height_m
    mapped, blind = GaitPlanner(geom), GaitPlanner(geom)
    for p in (mapped, blind):
        p.request(BodyVelocity(0.05), Gait.ONE_BY_ONE)
        p.reset(0.0, np.array([-0.35, 0.0, height]), 0.0, feet)
        p.sense_touch_down(0.015)
        p._table_index = PHASE_TABLES[Gait.ONE_BY_ONE].steps.index(frozenset({0}))  # leg 1's turn next
    mapped.set_ground_map(MappedGround.of(box, R))
    dt, t = 0.002, 0.0
    steps = {}
    while t < 6.0:
        for p in (mapped, blind):
            p.update(t, (True,) * 6)
        steps.setdefault(mapped._step.index, mapped._step)
        t += dt
    raise_, after = steps[1], steps[2]
    assert not raise_.swings  # the body rises first, no foot moves
    rise = raise_.body(raise_.duration_s)[0][2] - raise_.body(0.0)[0][2]
    assert any(rise == pytest.approx(dz, abs=1e-9) for dz in RAISE_STEPS_M)
    events = [e.message for e in mapped.drain_events()]
    assert f"step 1: body up {rise * 100:.0f} cm to lift leg 1 over its way" in events
    assert set(after.swings) == {0}  # then leg 1 steps, from the raised height, onto the box
    assert after.swings[0].end_w_m[2] > top
    assert step_checks.check_walk(mapped, after)[0] is None
    assert mapped._feet_w[0, 0] > feet[0, 0] + 0.2
    assert not any("body up" in e.message for e in blind.drain_events())  # blind, it sees no box to lift over


def test_mapped_ground_no_step_leaves_a_standing_foot_far_behind(geom) -> None:
    """On a map, a walking step may not carry the body so far that a standing foot ends more than MAX_BEHIND_M
    behind its place under the body, further than it started: leg 1 stands 0.25 m behind, leg 2 swings. The
    stride is shortened to what leaves leg 1 at most MAX_BEHIND_M behind; standing still is no violation (the
    foot is no further behind); blind, there is no such limit."""
    feet = _feet_on_floor(geom)
    feet[0, 0] -= 0.25
    mapped, blind = GaitPlanner(geom), GaitPlanner(geom)
    for p in (mapped, blind):
        p.request(BodyVelocity(0.1), Gait.ONE_BY_ONE)
        p.reset(0.0, np.array([-0.35, 0.0, geom.body.standing_height_m]), 0.0, feet)
        p.sense_touch_down(0.015)
    mapped.set_ground_map(MappedGround.of(_map(), R))
    params = DEFAULT_PARAMS[Gait.ONE_BY_ONE]
    prev, swing = mapped._step, frozenset({1})

    def behind_at_end(step):
        end = step.body(step.duration_s)[0]
        return end[0] + geom.nominal_feet_in_body[0, 0] - feet[0, 0]

    full = mapped._make_step(prev, 1, Gait.ONE_BY_ONE, params, swing, BodyVelocity(0.1), 1.4)
    assert (
        behind_at_end(full) > MAX_BEHIND_M and step_checks.check(mapped, full)[0] is None
    )  # in reach: only this limits it
    assert step_checks.behind_violation(mapped, full) == f"leg 1 {behind_at_end(full):.2f} m behind its place"
    still = mapped._make_step(prev, 1, Gait.ONE_BY_ONE, params, swing, BodyVelocity(), 1.4)
    assert step_checks.behind_violation(mapped, still) is None
    assert step_checks.behind_violation(blind, full) is None
    step = mapped._feasible_step(prev, 1, Gait.ONE_BY_ONE, params, swing, BodyVelocity(0.1))
    assert 0.25 < behind_at_end(step) and behind_at_end(step) <= MAX_BEHIND_M + 1e-9
    assert any("leg 1" in e.message and "behind its place" in e.message for e in mapped.drain_events())
