"""Joint servo: gains from bandwidth and damping, analytic step response, limits, bad input."""

import math

import numpy as np
import pytest

from backend.control.servo import JointServo, ServoConfig, servo_force, servo_gains
from backend.params import bounds_of

MASS_KG = 40.0


def test_servo_gains_from_bandwidth_and_damping():
    gains = servo_gains(ServoConfig(bandwidth_rad_s=100.0, damping_ratio=0.5), MASS_KG, 3300.0)
    assert gains.kp_n_per_m == pytest.approx(4e5)  # DESIGN.md: kp 4e5 N/m
    assert gains.kv_n_s_per_m == pytest.approx(4e3)  # and kv 4e3 N s/m


def test_servo_step_response_matches_second_order_analytic():
    """A free mass under the servo: e(t) = e0 exp(-zeta w t) (cos wd t + zeta/sqrt(1-zeta^2) sin wd t)."""
    config = ServoConfig(bandwidth_rad_s=60.0, damping_ratio=0.3)
    servo = JointServo(config, reflected_mass_kg=MASS_KG, force_limit_n=1e9)
    dt, e0 = 1e-5, 0.01
    q, qd = np.zeros((6, 3)), np.zeros((6, 3))
    q_ref = np.full((6, 3), e0)
    w, z = config.bandwidth_rad_s, config.damping_ratio
    wd = w * math.sqrt(1 - z * z)
    worst = 0.0
    for k in range(int(0.2 / dt)):
        t = k * dt
        expected = e0 * math.exp(-z * w * t) * (math.cos(wd * t) + z / math.sqrt(1 - z * z) * math.sin(wd * t))
        worst = max(worst, abs((q_ref[0, 0] - q[0, 0]) - expected))
        force = servo.update(q, qd, q_ref).force_n
        qd = qd + force / MASS_KG * dt  # semi-implicit Euler, error O(dt)
        q = q + qd * dt
    assert worst < 0.005 * e0


def test_servo_force_saturates_at_thrust():
    gains = servo_gains(ServoConfig(), MASS_KG, 3300.0)
    force = servo_force(np.zeros(3), np.zeros(3), np.array([0.1, -0.1, 1e-4]), np.zeros(3), gains)
    np.testing.assert_allclose(force, [3300.0, -3300.0, 40.0])
    out = JointServo(ServoConfig(), reflected_mass_kg=MASS_KG, force_limit_n=3300.0).update(
        np.zeros((6, 3)), np.zeros((6, 3)), np.full((6, 3), 0.1)
    )
    assert out.saturated.all()
    np.testing.assert_allclose(out.tracking_error_m, 0.1)


def test_servo_velocity_feedforward_cancels_damping():
    gains = servo_gains(ServoConfig(), MASS_KG, 3300.0)
    force = servo_force(np.zeros(3), np.full(3, 0.2), np.zeros(3), np.full(3, 0.2), gains)
    np.testing.assert_allclose(force, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"bandwidth_rad_s": 500.0}, "bandwidth_rad_s = 500.0 rad/s is outside"),
        ({"damping_ratio": float("nan")}, "damping_ratio must be a finite number"),
        ({"damping_ratio": True}, "finite number"),
        ({"bandwidth_rad_s": "fast"}, "finite number"),
    ],
)
def test_servo_config_rejects_out_of_bounds(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ServoConfig(**kwargs)


def test_servo_config_declares_slider_bounds():
    bounds = bounds_of(ServoConfig)
    assert set(bounds) == {"bandwidth_rad_s", "damping_ratio"}
    for b in bounds.values():
        assert b.min <= b.default <= b.max and b.step > 0


@pytest.mark.parametrize("bad", [np.zeros(18), np.full((6, 3), np.nan), np.zeros((6, 2))])
def test_servo_rejects_bad_setpoints(bad):
    servo = JointServo(ServoConfig(), reflected_mass_kg=MASS_KG, force_limit_n=3300.0)
    with pytest.raises(ValueError, match="servo position set-point"):
        servo.update(np.zeros((6, 3)), np.zeros((6, 3)), bad)
