"""Walking in real MuJoCo: the three gaits, sideways, turning, gait switches (issue: walking)."""

import functools
import math

import numpy as np
import pytest

from backend.control.gaits import Gait
from backend.scenarios.walk import WalkSpec, run_walk

GAIT_RUNS = {
    Gait.TRIPOD: WalkSpec(gait=Gait.TRIPOD, vx_mps=0.17, duration_s=20.0),
    Gait.QUADRUPED: WalkSpec(gait=Gait.QUADRUPED, vx_mps=0.10, duration_s=33.0),
    Gait.ONE_BY_ONE: WalkSpec(gait=Gait.ONE_BY_ONE, vx_mps=0.05, duration_s=72.0),
}
DUTY = {Gait.TRIPOD: 1 / 2, Gait.QUADRUPED: 2 / 3, Gait.ONE_BY_ONE: 5 / 6}


@functools.cache
def _forward(gait: Gait) -> dict:
    """One straight walk per gait, shared by the tests below."""
    from robot_model import REFERENCE

    summary, _ = run_walk(REFERENCE, GAIT_RUNS[gait])
    return summary


@pytest.mark.parametrize("gait", list(GAIT_RUNS), ids=lambda g: g.value)
def test_walk_each_gait_covers_3_m_straight(gait):
    s = _forward(gait)
    assert not s["fell"]
    assert s["distance_m"] >= 3.0, s["distance_m"]
    assert s["lateral_drift_m"] < 0.03 * s["distance_m"]
    assert abs(s["heading_error_rad"]) < math.radians(3.0)
    assert s["max_tracking_error_m"] < 0.005


@pytest.mark.parametrize("gait", list(GAIT_RUNS), ids=lambda g: g.value)
def test_walk_measured_duty_factor_matches_gait(gait):
    duty = np.array(_forward(gait)["duty_factor_measured"])
    assert duty.shape == (6,)
    assert np.all(np.abs(duty - DUTY[gait]) <= 0.05), duty


def test_walk_tripod_mean_speed_at_least_0_15():
    assert _forward(Gait.TRIPOD)["mean_speed_mps"] >= 0.15


def test_walk_sideways(geom):
    s, _ = run_walk(geom, WalkSpec(gait=Gait.TRIPOD, vx_mps=0.0, vy_mps=0.12, duration_s=12.0))
    assert not s["fell"]
    assert s["distance_m"] > 1.0
    assert s["lateral_drift_m"] < 0.03 * s["distance_m"]  # across the commanded (sideways) direction
    assert abs(s["heading_error_rad"]) < math.radians(3.0)


def test_walk_turns_in_place_90_deg_at_commanded_rate(geom):
    s, _ = run_walk(geom, WalkSpec(gait=Gait.TRIPOD, vx_mps=0.0, yaw_rate_rad_s=0.15, duration_s=13.0))
    assert not s["fell"]
    assert s["yaw_total_rad"] >= math.pi / 2
    assert s["yaw_rate_measured_rad_s"] == pytest.approx(0.15, rel=0.10)
    assert s["lateral_drift_m"] < 0.05  # turning in place: the body stays put


def test_walk_gait_switches_mid_walk_without_fall_or_jump(geom):
    spec = WalkSpec(
        gait=Gait.TRIPOD,
        vx_mps=0.15,
        duration_s=26.0,
        switches=((6.0, Gait.ONE_BY_ONE), (16.0, Gait.QUADRUPED)),
    )
    s, log = run_walk(geom, spec)
    assert not s["fell"]
    assert s["max_setpoint_jump_m"] < 0.005
    assert {g.value for g in log.gait} == {"tripod", "one-by-one", "quadruped"}
    kinds = [e["message"] for e in s["events"] if e["kind"] == "gait"]
    assert any("tripod -> one-by-one" in m for m in kinds) and any("one-by-one -> quadruped" in m for m in kinds)
