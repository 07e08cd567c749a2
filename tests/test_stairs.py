"""Climbing-stairs gait (paper 4.1.1): gait table, stair world and map, footholds, body pitch, refusals,
and a real MuJoCo climb (two 0.12 m steps up; the full 4 up and down is the CLI scenario, ~3.5 min)."""

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from backend.cli.main import main
from backend.control.gaits import DEFAULT_PARAMS, PHASE_TABLES, Gait, LegPhase
from backend.control.planner import BodyVelocity, GaitPlanner
from backend.control.stability import convex_hull, edge_distances
from backend.control.stairs import (
    DESCENT_STEPS,
    FLAT,
    body_height_for_rise_m,
    foothold_on_stairs,
    on_stairs,
    profile_from_map,
    swing_legs_for,
)
from backend.perception.elevation import ElevationMap
from backend.world.staircase import MAX_RISE_M, MIN_RUN_M, StaircaseSpec
from robot_model.geometry import REFERENCE
from robot_model.kinematics import body_ik
from robot_model.leg import limit_margins
from robot_model.mass import cog_world
from robot_model.rotations import mat_to_rpy


def _legs(*one_based: int) -> frozenset[int]:
    return frozenset(leg - 1 for leg in one_based)


def test_stairs_gait_table_two_quadruped_then_two_one_by_one_steps() -> None:
    table = PHASE_TABLES[Gait.STAIRS]
    assert Gait.parse("stairs") is Gait.STAIRS
    assert table.supports == (4, 4, 5, 5)  # 4+2, 4+2, 5+1, 5+1
    assert table.steps == (_legs(3, 6), _legs(1, 2), _legs(4), _legs(5))  # rear legs never together going up
    assert table.duty_factor == pytest.approx(3 / 4)
    down = [swing_legs_for(k, True) for k in range(4)]
    assert down == list(DESCENT_STEPS) == [_legs(3, 6), _legs(2), _legs(1), _legs(4, 5)]
    assert sorted(leg for step in down for leg in step) == list(range(6))  # every leg once per cycle
    assert [swing_legs_for(k, False) for k in range(4)] == list(table.steps)


def test_stairs_staircase_refuses_bad_dimensions_naming_the_limit() -> None:
    with pytest.raises(ValueError, match=r"rise 0.2 m is outside .* \(MAX_RISE_M"):
        StaircaseSpec(rise_m=0.2)
    with pytest.raises(ValueError, match="rise_m must be a finite number"):
        StaircaseSpec(rise_m=math.nan)
    with pytest.raises(ValueError, match=r"run -0.3 m is outside .* \(MIN_RUN_M"):
        StaircaseSpec(run_m=-0.3)
    with pytest.raises(ValueError, match=r"steps must be an integer in \[1, 10\], got 0"):
        StaircaseSpec(steps=0)
    with pytest.raises(ValueError, match="landing"):
        StaircaseSpec(landing_m=0.5)
    assert MAX_RISE_M < 0.175  # the legs reach ~0.175 m up from a nominal foothold
    assert MIN_RUN_M > 0.14


def test_stairs_cli_refuses_bad_dimensions(capsys) -> None:
    assert main(["scenario", "stairs", "--rise", "0.25", "--out", "unused"]) == 1
    assert "MAX_RISE_M" in capsys.readouterr().err
    assert main(["scenario", "stairs", "--steps", "0", "--out", "unused"]) == 1
    assert "steps must be an integer" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["scenario", "stairs", "--rise", "nan", "--out", "unused"])
    assert "finite" in capsys.readouterr().err


def test_stairs_profile_from_map_matches_ground_truth() -> None:
    spec = StaircaseSpec()
    seen = profile_from_map(spec.elevation_map(), (0.0, 0.0), 0.0)
    assert seen.rise_m == pytest.approx(spec.rises_m)  # four up, four down
    assert np.abs(np.array(seen.riser_s_m) - spec.riser_x_m).max() <= 0.02  # one map cell
    assert seen.height_m(np.array([0.0, 1.0, 2.5, 3.4, 5.0])) == pytest.approx([0.0, 0.12, 0.48, 0.36, 0.0])


def test_stairs_profile_from_a_scan_like_map_takes_the_treads_heights() -> None:
    """A scanned map's treads are not at 0, rise, 2 rise: here the ground stands 1 cm up, each tread a few mm
    off, risers are 6 cm slopes and the heights carry 3 mm of noise. The profile's heights are the treads'
    (within 2 mm), so a trusted stairs plan does not put its feet into them."""
    spec = StaircaseSpec()
    exact = spec.elevation_map()
    rng = np.random.default_rng(3)
    heights = exact.heights + 0.01  # the scan's ground offset
    xs, _ = exact.cell_centres()
    tread_error = np.array([0.0, 0.004, -0.003, 0.005, 0.002, -0.004, 0.003, -0.002, 0.0])
    risers = np.asarray(spec.riser_x_m)
    tread = np.searchsorted(risers, xs)  # 0 before the first riser
    heights = heights + tread_error[tread][None, :]
    for x in risers:  # risers smeared into 6 cm slopes, as binning and filling do
        near = np.abs(xs - x) < 0.03
        heights[:, near] = np.nan
    filled = np.array([np.interp(xs, xs[np.isfinite(row)], row[np.isfinite(row)]) for row in heights])
    filled += rng.normal(0.0, 0.003, filled.shape)
    scan = ElevationMap(exact.origin_xy_m, exact.resolution_m, filled, np.ones_like(filled, dtype=bool))
    seen = profile_from_map(scan, (0.0, 0.0), 0.0)
    centres = np.concatenate([[risers[0] - 0.3], (risers[:-1] + risers[1:]) / 2, [risers[-1] + 0.3]])
    truth = spec.profile().height_m(centres) + 0.01 + tread_error[: len(centres)]
    assert seen.height_m(centres) == pytest.approx(truth, abs=0.002)
    assert seen.base_z_m == pytest.approx(0.01, abs=0.002)


def test_stairs_footholds_stay_off_the_edges_and_climb_one_riser_per_swing() -> None:
    profile = StaircaseSpec().profile()  # risers at 0.85, 1.15, ...
    margin = 0.07
    for aim in np.linspace(0.5, 2.0, 61):
        start = np.array([aim - 0.25, 0.0])
        foot = foothold_on_stairs(profile, np.array([aim, 0.3]), 0.03, margin, start)
        assert np.abs(np.array(profile.riser_s_m) - foot[0]).min() >= margin - 1e-9
        assert foot[2] == pytest.approx(profile.height_m(foot[0]) + 0.03)
        assert abs(profile.tread_index(foot[0]) - profile.tread_index(start[0])) <= 1
    ahead = foothold_on_stairs(profile, np.array([0.84, 0.0]), 0.03, margin, np.array([0.6, 0.0]))
    back = foothold_on_stairs(profile, np.array([0.84, 0.0]), 0.03, margin, np.array([0.6, 0.0]), forward=False)
    assert ahead[0] == pytest.approx(0.92) and back[0] == pytest.approx(0.78)
    assert FLAT.height_m(3.0) == 0.0 and FLAT.safe_s_m(3.0, margin) == 3.0


def test_stairs_body_height_grows_with_the_rise() -> None:
    assert body_height_for_rise_m(0.12) == pytest.approx(0.89)
    assert body_height_for_rise_m(0.02) >= 0.85 and body_height_for_rise_m(0.5) <= 0.92


def _plan(spec: StaircaseSpec, until_x_m: float, dt_s: float = 0.1, fine_s: tuple[float, float] = (0.0, 0.0)):
    """The planner alone along the staircase: yields each sampled PlannedState (every ms in ``fine_s``)."""
    planner = GaitPlanner(REFERENCE)
    feet = REFERENCE.nominal_feet_in_body + np.array([0.0, 0.0, 0.82])
    planner.reset(0.0, np.array([0.0, 0.0, 0.82]), 0.0, feet)
    planner.set_stairs(spec.profile())
    params = replace(DEFAULT_PARAMS[Gait.STAIRS], step_period_s=3.0, step_height_m=0.03, body_height_m=0.89)
    planner.request(BodyVelocity(spec.run_m / (4 * 3.0)), Gait.STAIRS, params)
    t = 0.0
    while t < 400.0:
        state = planner.update(t)
        yield planner, state
        if state.body_pos_w_m[0] > until_x_m:
            return
        t += 0.001 if fine_s[0] <= t < fine_s[1] else dt_s
    raise AssertionError("the plan did not get past the stairs")


def test_stairs_plan_up_and_down_is_reachable_and_statically_stable() -> None:
    """4 x 0.12 / 0.30 m up, landing, down: every planned instant inside the workspace, the planned COG
    inside the support polygon, body pitched nose up then down, z following the stairs."""
    spec = StaircaseSpec()
    pitches, margins, heights, stairs_seen = [], [], [], False
    for planner, state in _plan(spec, spec.end_x_m + 0.7):
        pose = body_ik(REFERENCE, state.body_pos_w_m, state.body_rot_w, state.feet_w_m)
        assert limit_margins(pose).min() > 0.0
        stance = [leg for leg in range(6) if state.phases[leg] is LegPhase.STANCE]
        cog = cog_world(REFERENCE, state.body_pos_w_m, state.body_rot_w, pose)
        margins.append(edge_distances(cog[:2], convex_hull(state.feet_w_m[stance, :2])).min())
        pitches.append(mat_to_rpy(state.body_rot_w)[1])
        heights.append(state.body_pos_w_m[2])
        stairs_seen = stairs_seen or planner.on_stairs
    assert min(margins) > 0.02
    assert math.degrees(min(pitches)) < -18.0 and math.degrees(max(pitches)) > 18.0  # slope atan(0.4) = 21.8 deg
    assert max(heights) == pytest.approx(0.48 + 0.89, abs=0.03)
    assert stairs_seen and not on_stairs(REFERENCE.nominal_feet_in_body, 0.0)


def test_stairs_planned_angular_velocity_matches_rotation() -> None:
    """body_angvel_w_rad_s is the derivative of body_rot_w (pitch about the yawed y axis): finite difference."""
    spec = StaircaseSpec()
    states = [s for _, s in _plan(spec, 1.2, fine_s=(31.0, 31.02)) if 31.0 <= s.time_s < 31.02]
    assert len(states) > 10
    for a, b in itertools.pairwise(states):
        dR = (b.body_rot_w - a.body_rot_w) / (b.time_s - a.time_s)
        omega = dR @ a.body_rot_w.T  # skew(w)
        w = np.array([omega[2, 1], omega[0, 2], omega[1, 0]])
        np.testing.assert_allclose(w, a.body_angvel_w_rad_s, atol=2e-4)
    assert abs(states[0].body_angvel_w_rad_s[1]) > 1e-3  # it does pitch here


@pytest.fixture(scope="module")
def climb():
    from backend.scenarios.stairs import StairsSpec, run_stairs

    staircase = StaircaseSpec(steps=2, down=False, first_riser_x_m=0.6)
    summary, series = run_stairs(REFERENCE, StairsSpec(staircase=staircase, time_limit_s=90.0))
    return summary, series


def test_stairs_mujoco_two_steps_up_without_falling(climb) -> None:
    summary, series = climb
    assert not summary["fell"]
    assert summary["steps_climbed_up"] == 2  # all six feet on the landing, ground truth
    assert summary["reached_end"]
    assert summary["min_margin"] > 0.0  # the observer's eq (25) margin over the whole run
    assert summary["min_cog_margin_m"] > 0.0  # ground truth COG projection inside the loaded feet
    assert summary["min_edge_distance_m"] > 0.03  # no foot rested on a nosing
    assert summary["max_nose_up_deg"] > 10.0  # the body pitches along the stairs
    assert series["body_z_m"].max() > 0.24 + 0.85
    assert summary["on_stairs_seen"]
    assert "on stairs" in summary["carry_refusal_on_stairs"]  # asking for a carrying gait mid-stairs: refused


def test_stairs_interrupted_swing_lands_on_a_tread_not_the_floor() -> None:
    """A halt (deadman) mid-swing on the stairs puts the swinging feet down on the treads' safe parts."""
    spec = StaircaseSpec()
    profile = spec.profile()
    for planner, state in _plan(spec, 1.2):  # noqa: B007 (the planner at the break is used below)
        if state.time_s > 40.0 and LegPhase.SWING in state.phases and state.step_fraction > 0.4:
            break
    swinging = [leg for leg in range(6) if state.phases[leg] is LegPhase.SWING]
    assert planner.touch_down(state.time_s, "test halt")
    landed = planner.update(state.time_s + 0.3)
    for leg in swinging:
        foot = landed.feet_w_m[leg]
        assert foot[2] == pytest.approx(profile.height_m(foot[0]) + 0.03)
        assert np.abs(np.array(profile.riser_s_m) - foot[0]).min() >= 0.07 - 1e-9


def test_stairs_a_foot_left_behind_steps_alone_to_its_place() -> None:
    """Rear foot 4 starts 0.25 m behind its place: no step of the stairs cycle fits (its stroke end), so
    instead of skipping steps with the foot still behind, the body holds and foot 4 steps alone under it;
    then the cycle goes on, every planned instant inside the workspace. (Without it the first two steps
    were skipped, "leg 4 actuator 1 stroke".)"""
    spec = StaircaseSpec()
    planner = GaitPlanner(REFERENCE)
    feet = REFERENCE.nominal_feet_in_body + np.array([0.0, 0.0, 0.82])
    feet[3, 0] -= 0.25
    planner.reset(0.0, np.array([0.0, 0.0, 0.82]), 0.0, feet)
    planner.set_stairs(spec.profile())
    params = replace(DEFAULT_PARAMS[Gait.STAIRS], step_period_s=3.0, step_height_m=0.03, body_height_m=0.89)
    planner.request(BodyVelocity(spec.run_m / (4 * 3.0)), Gait.STAIRS, params)
    messages, t = [], 0.0
    while t < 10.0:
        state = planner.update(t)
        pose = body_ik(REFERENCE, state.body_pos_w_m, state.body_rot_w, state.feet_w_m)
        assert limit_margins(pose).min() > 0.0
        messages += [e.message for e in planner.drain_events() if e.kind == "stride"]
        t += 0.05
    assert messages[0] == "step 1: leg 4 steps alone to its place"
    assert not any("skipped" in m for m in messages)
    assert planner.footholds_w_m[3, 0] > feet[3, 0] + 0.2
