"""Controller.step in real MuJoCo: diagram order, telemetry, commands that must be refused."""

import math

import numpy as np
import pytest
from rig import Rig

from backend.control.controller import Command, validate_command
from backend.control.gaits import Gait


@pytest.fixture
def rig(geom):
    return Rig(geom)


def test_controller_holds_stance_without_command(rig, geom):
    telemetry = rig.run(Command(), 1.0)
    frame = rig.frame
    assert abs(frame.body_pos_w_m[2] - geom.body.standing_height_m) < 0.005
    assert all(telemetry[-1].contact)
    assert np.abs(telemetry[-1].tracking_error_m).max() < 0.002


@pytest.mark.parametrize(
    ("command", "reason"),
    [
        (Command(vx_mps=float("nan")), "vx_mps must be a finite number"),
        (Command(vx_mps=10.0), "speed 10.00 m/s is beyond"),
        (Command(vy_mps=float("inf")), "vy_mps must be a finite number"),
        (Command(yaw_rate_rad_s=50.0), "yaw rate"),
        (Command(vx_mps=True), "vx_mps must be a finite number"),
        (Command(vx_mps="fast"), "vx_mps must be a finite number"),
        (Command(gait="gallop"), "gait must be one of"),
    ],
)
def test_controller_refuses_impossible_command_and_keeps_walking(rig, command, reason):
    rig.run(Command(0.1), 0.5)
    telemetry = rig.run(command, 0.5)
    events = [e for t in telemetry for e in t.events if e.kind == "refused"]
    assert len(events) == 1 and reason in events[0].message
    assert telemetry[-1].command.vx_mps == pytest.approx(0.1)  # the last good command stands
    assert np.all(np.isfinite(telemetry[-1].q_ref_m))


def test_controller_validate_accepts_reasonable_command():
    assert validate_command(Command(0.1, -0.05, 0.2, Gait.QUADRUPED)) is None


def test_controller_telemetry_snapshot(rig):
    telemetry = rig.run(Command(0.1, gait=Gait.TRIPOD), 1.0)
    tel = telemetry[-1]
    assert tel.gait is Gait.TRIPOD
    assert tel.q_ref_m.shape == tel.qd_ref_mps.shape == tel.tracking_error_m.shape == (6, 3)
    assert len(tel.leg_phase) == len(tel.contact) == 6
    assert tel.time_s == pytest.approx(1.0)
    assert math.isfinite(tel.planned_body_yaw_rad)
