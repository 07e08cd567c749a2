"""Posture block: the level trim as math (integral of the measured less the planned tilt, clipped), and its
rotation."""

import math
from dataclasses import replace

import numpy as np
import pytest

from backend.control.posture import PostureConfig, PostureController, leveled_rotation
from backend.params import bounds_of
from robot_model.rotations import mat_to_rpy, rot_y, rot_z
from tests.test_compliance import _plan


def test_posture_trim_integrates_against_measured_tilt(geom) -> None:
    posture = PostureController(PostureConfig(tilt_gain_per_s=2.0), dt_s=0.002)
    plan = _plan(geom, landing=False)
    for _ in range(100):  # 0.2 s of a steady 1 deg roll, -0.5 deg pitch
        out = posture.update(plan, np.radians([1.0, -0.5, 0.0]))
    assert np.degrees(posture.tilt_rad) == pytest.approx([-0.4, 0.2], abs=1e-9)  # -k t (roll, pitch)
    assert np.degrees(mat_to_rpy(out.body_rot_w)[:2]) == pytest.approx([-0.4, 0.2], abs=1e-6)
    assert np.array_equal(out.body_pos_w_m, plan.body_pos_w_m)


def test_posture_trim_holds_the_plans_pitch_on_a_slope(geom) -> None:
    """A plan pitched 6 deg nose up (a slope): a body measured at that pitch needs no trim; 1 deg short of it
    is trimmed toward it at -k (measured - planned)."""
    posture = PostureController(PostureConfig(tilt_gain_per_s=2.0), dt_s=0.002)
    plan = _plan(geom, landing=False)
    pitched = replace(plan, body_rot_w=plan.body_rot_w @ rot_y(math.radians(-6.0)))
    for _ in range(100):
        out = posture.update(pitched, np.radians([0.0, -6.0, 0.0]))
    assert posture.tilt_rad == pytest.approx([0.0, 0.0], abs=1e-12)
    assert np.degrees(mat_to_rpy(out.body_rot_w)[1]) == pytest.approx(-6.0)
    for _ in range(100):
        posture.update(pitched, np.radians([0.0, -5.0, 0.0]))
    assert np.degrees(posture.tilt_rad) == pytest.approx([0.0, -0.4], abs=1e-9)


def test_posture_trim_is_clipped(geom) -> None:
    posture = PostureController(PostureConfig(max_tilt_deg=2.0))
    plan = _plan(geom, landing=False)
    for _ in range(5000):
        posture.update(plan, np.radians([20.0, 20.0, 0.0]))
    assert np.degrees(posture.tilt_rad) == pytest.approx([-2.0, -2.0])


def test_posture_leveled_rotation_keeps_yaw() -> None:
    rot = leveled_rotation(rot_z(0.7), 0.01, -0.02)
    assert mat_to_rpy(rot) == pytest.approx([0.01, -0.02, 0.7])


def test_posture_config_bounds_and_errors(geom) -> None:
    assert set(bounds_of(PostureConfig)) == {"tilt_gain_per_s", "max_tilt_deg"}
    with pytest.raises(ValueError, match="max_tilt_deg"):
        PostureConfig(max_tilt_deg=math.nan)
    off = PostureController(PostureConfig(enabled=False))
    plan = _plan(geom, landing=False)
    assert off.update(plan, np.radians([5.0, 5.0, 0.0])) is plan
