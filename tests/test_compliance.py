"""Compliance block: the impedance as math (eqs 18-20), signs, bounds, desired forces, touch-down re-basing."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from backend.control.compliance import (
    SUPPORT_SETS,
    ComplianceConfig,
    ComplianceController,
    FootImpedance,
    desired_forces_n,
    discretise_impedance,
    largest_shares_n,
    load_shares_n,
    static_shares_n,
    step_response_m,
)
from backend.control.gaits import Gait, LegPhase
from backend.control.planner import BodyVelocity, PlannedState
from backend.params import bounds_of
from robot_model.kinematics import body_ik, nominal_stance_q

DT_S = 0.002


def _simulate_step(mass: float, damping: float, stiffness: float, force: float, n: int) -> np.ndarray:
    a, b = discretise_impedance(mass, damping, stiffness, DT_S)
    state = np.zeros(2)
    out = []
    for _ in range(n):
        state = a @ state + b * force
        out.append(state[0])
    return np.array(out)


@pytest.mark.parametrize(
    ("mass", "damping", "stiffness"),
    [
        (4.0, 800.0, 8000.0),  # the default z: overdamped
        (10.0, 2000.0, 20000.0),  # the default x-y
        (2.0, 2.0 * math.sqrt(2.0 * 5000.0), 5000.0),  # critically damped
        (5.0, 50.0, 20000.0),  # lightly damped (zeta 0.08)
    ],
)
def test_impedance_step_response_matches_analytic(mass: float, damping: float, stiffness: float) -> None:
    force = 100.0
    n = 1000  # 2 s
    discrete = _simulate_step(mass, damping, stiffness, force, n)
    t = DT_S * np.arange(1, n + 1)
    analytic = step_response_m(force, mass, damping, stiffness, t)
    static = force / stiffness
    assert np.max(np.abs(discrete - analytic)) < 0.01 * static  # within 1 % of the final value, at every tick
    assert analytic[-1] == pytest.approx(static, rel=0.01)  # and the response itself reaches F / K


def test_impedance_analytic_response_solves_the_ode() -> None:
    """Finite differences of the analytic response satisfy M x'' + B x' + K x = F."""
    mass, damping, stiffness, force = 3.0, 300.0, 12000.0, 50.0
    h = 1e-5
    t = np.linspace(0.01, 0.5, 50)
    x = step_response_m(force, mass, damping, stiffness, t)
    xd = (
        step_response_m(force, mass, damping, stiffness, t + h)
        - step_response_m(force, mass, damping, stiffness, t - h)
    ) / (2 * h)
    xdd = (
        step_response_m(force, mass, damping, stiffness, t + h)
        - 2 * x
        + step_response_m(force, mass, damping, stiffness, t - h)
    ) / h**2
    assert np.allclose(mass * xdd + damping * xd + stiffness * x, force, rtol=0, atol=1e-3 * force)


def test_impedance_unexpected_ground_force_retracts_foot() -> None:
    """Upward ground force on a swing foot -> dX up (retract); a push from +x -> the foot gives way to +x."""
    imp = FootImpedance(ComplianceConfig(), DT_S)
    error = np.zeros((6, 3))
    error[2, 2] = 200.0  # the ground pushes foot 3 up
    error[4, 0] = 100.0  # something pushes foot 5 forward
    for _ in range(500):
        offset, _ = imp.update(error)
    assert offset[2, 2] == pytest.approx(200.0 / ComplianceConfig().stiffness_z_n_per_m, rel=0.01)
    assert offset[4, 0] == pytest.approx(100.0 / ComplianceConfig().stiffness_xy_n_per_m, rel=0.01)
    assert np.count_nonzero(np.abs(offset) > 1e-12) == 2


def test_impedance_offset_is_clamped_without_windup() -> None:
    cfg = ComplianceConfig(max_offset_z_m=0.01)
    imp = FootImpedance(cfg, DT_S)
    error = np.zeros((6, 3))
    error[0, 2] = 5000.0  # would settle at 0.625 m
    for _ in range(500):
        offset, rate = imp.update(error)
    assert offset[0, 2] == pytest.approx(0.01)
    assert rate[0, 2] == 0.0
    error[0, 2] = 0.0
    offset, _ = imp.update(error)
    assert offset[0, 2] < 0.01  # leaves the limit at once: nothing wound up


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("stiffness_z_n_per_m", float("nan")),
        ("mass_z_kg", 0.0),
        ("damping_xy_n_s_per_m", 1e9),
        ("landing_depth_m", -0.01),
    ],
)
def test_compliance_config_rejects_bad_values(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        ComplianceConfig(**{field: value})


def test_compliance_config_has_slider_bounds() -> None:
    bounds = bounds_of(ComplianceConfig)
    assert {"mass_z_kg", "damping_z_n_s_per_m", "stiffness_z_n_per_m", "landing_depth_m"} <= set(bounds)
    assert all(b.min <= b.default <= b.max and b.unit for b in bounds.values())


def test_discretise_impedance_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="stiffness"):
        discretise_impedance(1.0, 10.0, -5.0, DT_S)
    with pytest.raises(ValueError, match="tick"):
        discretise_impedance(1.0, 10.0, 5.0, float("nan"))


def test_desired_forces_zero_in_swing_tracked_in_stance() -> None:
    phases = (LegPhase.SWING, LegPhase.STANCE) * 3
    measured = np.arange(18.0).reshape(6, 3)
    desired = desired_forces_n(phases, measured)
    assert np.all(desired[0::2] == 0.0)
    assert np.array_equal(desired[1::2], measured[1::2])


def _plan(geom, landing: bool) -> PlannedState:
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    feet = p0 + geom.nominal_feet_in_body
    phases = (LegPhase.SWING,) + (LegPhase.STANCE,) * 5
    return PlannedState(
        time_s=0.0,
        body_pos_w_m=p0,
        body_yaw_rad=0.0,
        body_rot_w=np.eye(3),
        body_vel_w_mps=np.zeros(3),
        body_angvel_w_rad_s=np.zeros(3),
        feet_w_m=feet,
        feet_vel_w_mps=np.zeros((6, 3)),
        phases=phases,
        gait=Gait.TRIPOD,
        step_index=1,
        step_fraction=0.9,
        command=BodyVelocity(),
        landing=(landing,) + (False,) * 5,
    )


def test_compliance_touch_down_reports_actual_foot_and_keeps_command(geom) -> None:
    """A landing foot in contact is reported at its FK position; after the planner moves the foot there
    the commanded foot (plan + dX) is where it was."""
    ctl = ComplianceController(geom, ComplianceConfig(), dt_s=DT_S)
    plan = _plan(geom, landing=True)
    q = nominal_stance_q(geom)
    q[0] += 0.004  # the encoders say leg 1 is a little longer than planned
    forces = np.zeros((6, 3))
    forces[0, 2] = 150.0
    out = ctl.update(plan, forces, (True,) * 6, q)
    assert set(out.touch_downs) == {0}
    actual = out.touch_downs[0]
    assert np.allclose(body_ik(geom, plan.body_pos_w_m, np.eye(3), np.vstack([actual, plan.feet_w_m[1:]])).q_m[0], q[0])
    commanded_before = out.plan.feet_w_m[0]
    moved = replace(plan, feet_w_m=np.vstack([actual, plan.feet_w_m[1:]]), phases=(LegPhase.STANCE,) * 6, landing=())
    after = ctl.update(moved, forces * 0.0, (True,) * 6, q)
    assert np.allclose(after.plan.feet_w_m[0], commanded_before, atol=1e-4)  # no jump (one tick of relaxation)


def test_compliance_no_touch_down_without_contact(geom) -> None:
    ctl = ComplianceController(geom, ComplianceConfig(), dt_s=DT_S)
    out = ctl.update(_plan(geom, landing=True), np.zeros((6, 3)), (False,) * 6, nominal_stance_q(geom))
    assert out.touch_downs == {}


def test_compliance_odometry_ignores_one_support_that_slid(geom) -> None:
    """A support foot that slid 13 mm down off a brick's edge after it landed does not drag the body
    estimate (the median of the supports, not the mean): a new foot is still placed where it is."""
    ctl = ComplianceController(geom, ComplianceConfig(), dt_s=DT_S)
    plan = _plan(geom, landing=True)
    real_feet = plan.feet_w_m.copy()
    real_feet[2, 2] -= 0.013  # leg 3 stands lower than its foothold says
    q = body_ik(geom, plan.body_pos_w_m, np.eye(3), real_feet).q_m
    forces = np.zeros((6, 3))
    forces[0, 2] = 150.0
    out = ctl.update(plan, forces, (True,) * 6, q, np.zeros(3))
    np.testing.assert_allclose(out.touch_downs[0], plan.feet_w_m[0], atol=1e-6)


def _balance(feet_xy: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Total vertical force and its two moments about the origin."""
    return np.array([f.sum(), f @ feet_xy[:, 0], f @ feet_xy[:, 1]])


def test_load_shares_keep_the_total_and_the_centre_of_pressure_and_are_the_least_squares_forces(geom) -> None:
    """Six feet, uneven measured loads: the shares have the same total and moments (the body feels no
    change), and they are the minimum-norm such forces: orthogonal to every load pattern that changes
    neither (the null space of the balance equations)."""
    rng = np.random.default_rng(4)
    xy = geom.nominal_feet_in_body[:, :2] + rng.normal(0.0, 0.05, (6, 2))
    measured = np.array([610.0, 40.0, 300.0, 0.0, 180.0, 145.0])
    shares = load_shares_n(xy, measured)
    np.testing.assert_allclose(_balance(xy, shares), _balance(xy, measured), rtol=1e-12)
    balance = np.vstack([np.ones(6), xy.T])
    null = np.linalg.svd(balance)[2][3:]  # (3, 6): load patterns with zero total and zero moments
    np.testing.assert_allclose(null @ shares, 0.0, atol=1e-9)
    assert np.ptp(shares) < np.ptp(measured)


def test_load_shares_of_a_symmetric_stance_loaded_at_its_centre_are_equal(geom) -> None:
    xy = geom.nominal_feet_in_body[:, :2]
    measured = np.array([400.0, 100.0, 250.0, 400.0, 100.0, 250.0])  # opposite feet alike: CoP at the centre
    shares = load_shares_n(xy, measured)
    np.testing.assert_allclose(shares, measured.sum() / 6.0, rtol=1e-12)


def test_load_shares_of_three_feet_or_feet_on_a_line_are_the_measured_loads() -> None:
    """Three feet carry a statically determinate load, and so do feet on one line (no null space)."""
    tri = np.array([[0.5, 0.5], [0.0, -0.7], [-0.5, 0.5]])
    np.testing.assert_array_equal(load_shares_n(tri, np.array([100.0, 600.0, 300.0])), [100.0, 600.0, 300.0])
    line = np.array([[x, 0.0] for x in (-0.5, -0.2, 0.1, 0.5)])
    np.testing.assert_array_equal(load_shares_n(line, np.array([10.0, 20.0, 30.0, 40.0])), [10.0, 20.0, 30.0, 40.0])


def test_load_sharing_on_springs_decays_as_a_first_order_system(geom) -> None:
    """Six supports on equal springs (k) under a fixed body: the load error e = F - shares obeys
    e(n+1) = (1 - k c dt) e(n) exactly (c = load_share_rate), the total and the centre of pressure
    stay what they were, and the loads end at their shares. The spring is each foot's leg and ground.
    (No settling time here: it only delays the start.)"""
    k, cfg = 2.0e5, ComplianceConfig(load_settle_s=0.0)
    ctl = ComplianceController(geom, cfg, dt_s=DT_S)
    plan = replace(_plan(geom, landing=False), phases=(LegPhase.STANCE,) * 6, landing=())
    xy = plan.feet_w_m[:, :2]
    free = np.array([500.0, 150.0, 260.0, 330.0, 90.0, 270.0])  # loads with no offsets
    shares = load_shares_n(xy, free)
    errors = []
    for _ in range(400):
        force = free - k * ctl.load_offset_z_m  # a retracted foot (offset up) carries less
        errors.append(force - shares)
        forces = np.zeros((6, 3))
        forces[:, 2] = force
        ctl.update(plan, forces, (True,) * 6, nominal_stance_q(geom))
    errors = np.array(errors)
    factor = 1.0 - k * cfg.load_share_rate_m_per_n_s * DT_S
    np.testing.assert_allclose(errors[1:], factor * errors[:-1], atol=1e-9)
    final = free - k * ctl.load_offset_z_m
    np.testing.assert_allclose(_balance(xy, final), _balance(xy, free), rtol=1e-9)
    assert np.abs(final - shares).max() < 0.01 * np.abs(free - shares).max()


def test_load_sharing_pushes_a_hanging_support_down_to_the_ground_and_lets_a_lifted_foot_go(geom) -> None:
    """Foot 4 stands 5 mm above its ground under a fixed body and carries nothing: out of contact it
    reaches down (at the mean load's rate) until it bears its share; once it swings, its offset decays
    with ``load_release_s``. (Left to the shares, it stayed hanging: the others' loads moved their
    centre of pressure away from it until its share was zero.)"""
    k, cfg = 2.0e5, ComplianceConfig()
    ctl = ComplianceController(geom, cfg, dt_s=DT_S)
    plan = replace(_plan(geom, landing=False), phases=(LegPhase.STANCE,) * 6, landing=())
    base = np.array([300.0, 300.0, 250.0, 0.0, 350.0, 250.0])  # loads with no offsets
    for _ in range(1000):
        force = np.maximum(base - k * ctl.load_offset_z_m, 0.0)
        force[3] = max(0.0, -k * (ctl.load_offset_z_m[3] + 0.005))
        forces = np.zeros((6, 3))
        forces[:, 2] = force
        ctl.update(plan, forces, tuple(force > 40.0), nominal_stance_q(geom))  # the observer's threshold
    assert ctl.load_offset_z_m[3] < -0.005
    np.testing.assert_allclose(force, load_shares_n(plan.feet_w_m[:, :2], force), atol=1.0)
    assert force[3] > 100.0
    swinging = replace(plan, phases=(LegPhase.STANCE,) * 3 + (LegPhase.SWING,) + (LegPhase.STANCE,) * 2)
    before = ctl.load_offset_z_m[3]
    ctl.update(swinging, np.zeros((6, 3)), (True,) * 6, nominal_stance_q(geom))
    assert ctl.load_offset_z_m[3] == pytest.approx(before * (1.0 - DT_S / cfg.load_release_s))


def test_load_sharing_off_leaves_the_supports_alone(geom) -> None:
    ctl = ComplianceController(geom, ComplianceConfig(load_share_rate_m_per_n_s=0.0), dt_s=DT_S)
    plan = replace(_plan(geom, landing=False), phases=(LegPhase.STANCE,) * 6, landing=())
    forces = np.zeros((6, 3))
    forces[:, 2] = [900.0, 0.0, 0.0, 0.0, 0.0, 300.0]
    for _ in range(50):
        ctl.update(plan, forces, (True,) * 6, nominal_stance_q(geom))
    np.testing.assert_array_equal(ctl.load_offset_z_m, 0.0)


def test_load_sharing_waits_until_the_supports_have_stood_for_the_settling_time(geom) -> None:
    """A tripod's swap or a foot seating on a brick lasts tens of milliseconds: the supports share load
    only once they have stood together for ``load_settle_s``, and a foot whose contact flickers starts
    its count again."""
    cfg = ComplianceConfig()
    ctl = ComplianceController(geom, cfg, dt_s=DT_S)
    plan = replace(_plan(geom, landing=False), phases=(LegPhase.STANCE,) * 6, landing=())
    forces = np.zeros((6, 3))
    forces[:, 2] = [900.0, 100.0, 100.0, 100.0, 100.0, 300.0]
    settle_ticks = round(cfg.load_settle_s / DT_S)
    for _ in range(settle_ticks - 1):
        ctl.update(plan, forces, (True,) * 6, nominal_stance_q(geom))
    np.testing.assert_array_equal(ctl.load_offset_z_m, 0.0)
    ctl.update(plan, forces, (True,) * 6, nominal_stance_q(geom))
    assert ctl.load_offset_z_m[0] > 0.0  # the overloaded foot starts to give
    held = ctl.load_offset_z_m.copy()
    ctl.update(plan, forces, (False,) + (True,) * 5, nominal_stance_q(geom))  # foot 1's contact flickers
    assert ctl.load_offset_z_m[0] == held[0]


def test_static_shares_of_the_nominal_tripod_are_its_moments_about_the_corner_line(geom) -> None:
    """Tripod 1-3-5 at the nominal stance, the COG over the body centre: the middle foot 3 carries the
    COG's distance from the line through feet 1 and 5 over its own (0.518 / 1.209 = 0.4285 W), the
    corners the rest, halved; sum and moments balance."""
    xy = geom.nominal_feet_in_body[[0, 2, 4], :2]
    w = geom.weight_n
    shares = static_shares_n(xy, np.zeros(2), w)
    line_y = xy[0, 1]
    middle = line_y / (line_y - xy[1, 1])
    np.testing.assert_allclose(shares, w * np.array([(1 - middle) / 2, middle, (1 - middle) / 2]), rtol=1e-12)
    assert middle == pytest.approx(0.4285, abs=1e-4)
    np.testing.assert_allclose(_balance(xy, shares), [w, 0.0, 0.0], atol=1e-9)


def test_static_shares_balance_any_cog_and_are_least_norm_on_six_feet(geom) -> None:
    rng = np.random.default_rng(7)
    xy = geom.nominal_feet_in_body[:, :2] + rng.normal(0.0, 0.05, (6, 2))
    cog = np.array([0.08, -0.05])
    shares = static_shares_n(xy, cog, 1000.0)
    np.testing.assert_allclose(_balance(xy, shares), [1000.0, 1000.0 * cog[0], 1000.0 * cog[1]], rtol=1e-12)
    null = np.linalg.svd(np.vstack([np.ones(6), xy.T]))[2][3:]
    np.testing.assert_allclose(null @ shares, 0.0, atol=1e-9)


def test_static_shares_need_three_feet_off_a_line() -> None:
    assert static_shares_n(np.array([[0.5, 0.5], [-0.5, 0.5]]), np.zeros(2), 100.0) is None
    line = np.array([[x, 0.1] for x in (-0.5, 0.0, 0.5, 0.7)])
    assert static_shares_n(line, np.zeros(2), 100.0) is None


@pytest.mark.parametrize("gait", [Gait.TRIPOD, Gait.QUADRUPED, Gait.ONE_BY_ONE, Gait.STAIRS])
def test_largest_shares_are_each_support_set_solved_alone(geom, gait) -> None:
    """All support sets at once equal each solved alone (and never below W / 6)."""
    rng = np.random.default_rng(11)
    xy = geom.nominal_feet_in_body[:, :2] + rng.normal(0.0, 0.04, (6, 2))
    cog, w = np.array([0.05, 0.02]), geom.weight_n
    expected = np.full(6, w / 6)
    for row in SUPPORT_SETS[gait]:
        legs = np.flatnonzero(row)
        expected[legs] = np.maximum(expected[legs], static_shares_n(xy[legs], cog, w))
    np.testing.assert_allclose(largest_shares_n(xy, cog, w, SUPPORT_SETS[gait]), expected, rtol=1e-12)


def _tripod_stance(geom) -> PlannedState:
    return replace(_plan(geom, landing=False), phases=(LegPhase.STANCE,) * 6, landing=())


def test_load_limit_yields_a_support_to_the_load_above_its_largest_share(geom) -> None:
    """Leg 3 carries 200 N above load_limit_ratio x its tripod share: its impedance takes dF = 200 N up
    (one exact tick of eq 18: dX = Bd[0] dF), and nothing else moves; below the limit nothing moves."""
    cfg = ComplianceConfig()
    ctl = ComplianceController(geom, cfg, dt_s=DT_S)
    plan = _tripod_stance(geom)
    limits = ctl.load_limits_n(plan, (True,) * 6)
    tripod = static_shares_n(plan.feet_w_m[[0, 2, 4], :2], plan.body_pos_w_m[:2], geom.weight_n)
    assert limits[2] == pytest.approx(cfg.load_limit_ratio * tripod[1], rel=1e-12)
    forces = np.zeros((6, 3))
    forces[:, 2] = 0.9 * limits
    out = ctl.update(plan, forces, (True,) * 6, nominal_stance_q(geom))
    np.testing.assert_allclose(out.offset_w_m, 0.0, atol=1e-12)
    forces[2, 2] = limits[2] + 200.0
    out = ctl.update(plan, forces, (True,) * 6, nominal_stance_q(geom))
    _, b = discretise_impedance(cfg.mass_z_kg, cfg.damping_z_n_s_per_m, cfg.stiffness_z_n_per_m, DT_S)
    assert out.offset_w_m[2, 2] == pytest.approx(b[0] * 200.0, rel=1e-9)
    assert out.offset_w_m[2, 2] > 0.0  # up: the overloaded foot gives way
    np.testing.assert_allclose(np.delete(out.offset_w_m, 2, axis=0), 0.0, atol=1e-12)


def test_load_limit_off_on_a_map_and_in_carrying_gaits_leaves_stance_tracked(geom) -> None:
    plan = _tripod_stance(geom)
    off = ComplianceController(geom, ComplianceConfig(load_limit=False), dt_s=DT_S)
    assert off.load_limits_n(plan, (True,) * 6) is None
    carrying = ComplianceController(geom, ComplianceConfig(), dt_s=DT_S)
    assert carrying.load_limits_n(replace(plan, gait=Gait.CARRY_TWO), (True,) * 6) is None
    forces = np.zeros((6, 3))
    forces[2, 2] = 5000.0
    out = off.update(plan, forces, (True,) * 6, nominal_stance_q(geom))
    np.testing.assert_allclose(out.offset_w_m, 0.0, atol=1e-12)
    on_a_map = carrying.update(plan, forces, (True,) * 6, nominal_stance_q(geom), limit_loads=False)
    np.testing.assert_allclose(on_a_map.offset_w_m, 0.0, atol=1e-12)


def test_load_limit_counts_three_standing_feet_as_the_support(geom) -> None:
    """A quadruped standing on three of its four supports (one hanging): the three carry the weight
    between them, so the limit is at least their determinate shares."""
    ctl = ComplianceController(geom, ComplianceConfig(), dt_s=DT_S)
    plan = replace(_tripod_stance(geom), gait=Gait.QUADRUPED)
    contact = (True, False, True, False, True, False)  # legs 1, 3, 5 stand
    limits = ctl.load_limits_n(plan, contact)
    three = static_shares_n(plan.feet_w_m[[0, 2, 4], :2], plan.body_pos_w_m[:2], geom.weight_n)
    assert np.all(limits[[0, 2, 4]] >= ctl.config.load_limit_ratio * three - 1e-9)


def test_load_limit_follows_a_load_the_foot_keeps(geom) -> None:
    """A steady overload is the foot's own after a few load_limit_follow_s: the foot first gives way, then
    its limit has risen to the load (the exact low-pass 1 - exp(-t / tau)) and it comes back."""
    cfg = ComplianceConfig()
    ctl = ComplianceController(geom, cfg, dt_s=DT_S)
    plan = _tripod_stance(geom)
    forces = np.zeros((6, 3))
    forces[:, 2] = 0.5 * ctl.load_limits_n(plan, (True,) * 6)
    forces[2, 2] = ctl.load_limits_n(plan, (True,) * 6)[2] + 200.0
    offsets = []
    for _ in range(5000):
        ctl.update(plan, forces, (True,) * 6, nominal_stance_q(geom))
        offsets.append(ctl.impedance.offset_m[2, 2])  # the impedance's dX (load sharing aside)
    assert max(offsets) > 0.005  # gave way by millimetres
    assert abs(offsets[-1]) < 1e-4  # and came back: 10 s = 20 tau
    held = forces[2, 2] * (1.0 - math.exp(-5000 * DT_S / cfg.load_limit_follow_s))
    assert ctl._steady_load_z_n[2] == pytest.approx(held, rel=1e-9)
