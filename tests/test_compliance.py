"""Compliance block: the impedance as math (eqs 18-20), signs, bounds, desired forces, touch-down re-basing."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from backend.control.compliance import (
    ComplianceConfig,
    ComplianceController,
    FootImpedance,
    desired_forces_n,
    discretise_impedance,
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
