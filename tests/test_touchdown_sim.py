"""Touch-down sensing in real MuJoCo: a late touch-down (ground lower than planned) is found by seeking."""

import re
from dataclasses import replace

import numpy as np

from backend.control.compliance import ComplianceConfig
from backend.control.controller import Command, Controller
from backend.control.gaits import Gait, GaitParams, LegPhase
from backend.control.posture import PostureConfig
from backend.scenarios.common import has_fallen
from backend.world.sim import SimRobot

BIAS_M = 0.03  # the controller believes the body 3 cm lower than it is: the real floor is lower than planned


def test_touchdown_late_feet_find_the_lower_floor(geom) -> None:
    sim = SimRobot(geom)
    controller = Controller(geom, compliance_config=ComplianceConfig(), posture_config=PostureConfig())
    frame = sim.read()
    controller.reset(replace(frame, body_pos_w_m=frame.body_pos_w_m - [0.0, 0.0, BIAS_M]))
    command = Command(0.1, gait=Gait.TRIPOD, params=GaitParams(step_period_s=2.0))
    events, fell = [], False
    for _ in range(round(7.0 / controller.control_dt_s)):
        actuators, tel = controller.step(frame, command)
        frame = sim.step(actuators)
        events += tel.events
        fell = fell or has_fallen(frame, geom)
    assert not fell
    late = [e for e in events if e.kind == "late"]
    found = [float(re.search(r"([\d.]+) m low", e.message).group(1)) for e in events if e.kind == "seek"]
    assert len(late) >= 3  # the first tripod's swings all end in the air ...
    # ... and each finds the floor 30 mm below its planned foothold (less a few mm: the legs' sag under load
    # puts the measured foot, placed at the commanded body pose, a little high)
    assert found and all(abs(d - BIAS_M) < 0.008 for d in found)
    assert frame.body_pos_w_m[0] > 0.2  # and walking goes on
    assert np.all(frame.foot_force_w_n[:, 2] > -50.0)


def test_touchdown_robot_stands_still_after_walking_with_compliance(geom) -> None:
    """Walk with compliance on, stop: the feet close the stance once (touched-down feet stop where they
    meet the ground, so a second try would land as far off), the body settles to its height above the
    footholds without a step, and the robot stands (no swing) within a few seconds."""
    sim = SimRobot(geom)
    controller = Controller(geom, compliance_config=ComplianceConfig(), posture_config=PostureConfig())
    frame = sim.read()
    controller.reset(frame)
    stop_s, settle_s, end_s = 4.0, 4.0, 10.0
    last_swing_s, start_z = -1.0, frame.body_pos_w_m[2]
    for k in range(round(end_s / controller.control_dt_s)):
        t = k * controller.control_dt_s
        command = Command(0.1 if t < stop_s else 0.0, gait=Gait.TRIPOD)
        actuators, tel = controller.step(frame, command)
        frame = sim.step(actuators)
        if LegPhase.SWING in tel.leg_phase:
            last_swing_s = t
    assert 0.0 < last_swing_s < stop_s + settle_s
    # touched-down feet are placed by leg odometry, not at the commanded body pose: the loaded legs' sag
    # is not added to every foothold, so flat ground reads flat and the planner's ground stays put
    footholds = controller.planner.footholds_w_m
    assert np.ptp(footholds[:, 2]) < 0.003
    assert abs(float(np.mean(footholds[:, 2])) - geom.leg.foot_radius_m) < 0.003
    assert abs(frame.body_pos_w_m[2] - start_z) < 0.005
    assert np.linalg.norm(frame.body_vel_w_mps) < 0.01
