"""The simulated robot in real MuJoCo: standing, sensors, pushes, bad input."""

import numpy as np
import pytest

from backend.control.servo import JointServo
from backend.frames import ActuatorCommand
from backend.scenarios.stand import run_stand
from backend.world.sim import SimConfig, SimRobot
from robot_model.geometry import GRAVITY_MPS2
from robot_model.kinematics import nominal_stance_q
from robot_model.leg import WorkspaceError


@pytest.fixture(scope="module")
def stand_summary():
    from robot_model import REFERENCE

    return run_stand(REFERENCE, 10.0)


@pytest.fixture
def sim(geom):
    return SimRobot(geom)


def _hold(sim, geom, seconds):
    servo = JointServo.for_robot(geom)
    q_ref = nominal_stance_q(geom)
    frame = sim.read()
    for _ in range(round(seconds / sim.config.control_dt_s)):
        frame = sim.step(ActuatorCommand(servo.update(frame.actuator_pos_m, frame.actuator_vel_mps, q_ref).force_n))
    return frame


def test_sim_stands_ten_seconds_at_height(stand_summary, geom):
    assert not stand_summary["fell"]
    assert stand_summary["duration_s"] == pytest.approx(10.0)
    assert abs(stand_summary["body_height_m"] - geom.body.standing_height_m) < 0.005
    assert stand_summary["body_height_std_m"] < 0.001


def test_sim_stand_closes_loops_and_carries_weight(stand_summary):
    assert stand_summary["max_loop_error_m"] < 0.001
    assert stand_summary["foot_force_sum_n"] == pytest.approx(stand_summary["weight_n"], rel=0.01)


def test_sim_feet_agree_with_robot_model_fk(stand_summary):
    """MuJoCo's feet equal robot_model's FK of the simulated actuator lengths within 1 mm."""
    assert stand_summary["max_fk_error_m"] < 0.001


def test_sim_middle_feet_carry_more_than_corners(stand_summary):
    fz = np.array(stand_summary["foot_force_z_n"])
    assert np.all(fz > 0.0)
    assert fz[[2, 5]].min() > 1.4 * fz[[0, 1, 3, 4]].max()


def test_sim_reset_stands_on_floor(sim, geom):
    frame = sim.reset()
    assert frame.time_s == 0.0
    np.testing.assert_allclose(sim.foot_positions_w()[:, 2], geom.leg.foot_radius_m, atol=1e-12)
    assert sim.loop_errors_m().max() < 1e-12
    np.testing.assert_allclose(frame.actuator_pos_m, nominal_stance_q(geom), atol=1e-12)


def test_sim_imu_reads_gravity_and_no_rotation_standing(sim, geom):
    frame = _hold(sim, geom, 0.5)
    np.testing.assert_allclose(frame.imu_acc_mps2, [0, 0, GRAVITY_MPS2], atol=0.05)
    np.testing.assert_allclose(frame.imu_gyro_rad_s, 0.0, atol=0.01)
    np.testing.assert_allclose(frame.imu_quat_wxyz, [1, 0, 0, 0], atol=1e-3)
    assert frame.time_s == pytest.approx(0.5)


def test_sim_push_at_front_turns_and_shoves_body(sim, geom):
    """A sideways push ahead of the COM gives +y momentum and a positive yaw rate, then ends."""
    _hold(sim, geom, 0.2)
    sim.apply_push([0.0, 300.0, 0.0], 0.1, [0.3, 0.0, 0.0])
    assert sim.push_active
    frame = _hold(sim, geom, 0.06)
    assert sim.push_active
    assert frame.body_vel_w_mps[1] > 0.0
    assert frame.body_angvel_w_rad_s[2] > 0.0
    _hold(sim, geom, 0.05)
    assert not sim.push_active
    assert np.all(sim.data.xfrc_applied == 0.0)


@pytest.mark.parametrize(
    ("force", "duration", "point", "message"),
    [
        ([np.nan, 0, 0], 0.1, None, "finite"),
        ([1, 2], 0.1, None, "3 finite numbers"),
        ("sideways", 0.1, None, "3 finite numbers"),
        ([6000, 0, 0], 0.1, None, "exceeds the 5000 N limit"),
        ([100, 0, 0], 0.0, None, "duration"),
        ([100, 0, 0], -1.0, None, "duration"),
        ([100, 0, 0], float("nan"), None, "duration"),
        ([100, 0, 0], "long", None, "duration"),
        ([100, 0, 0], 0.1, [2.0, 0, 0], "on the body"),
        ([100, 0, 0], 0.1, [0, np.inf, 0], "on the body"),
    ],
)
def test_sim_push_rejects_garbage_and_keeps_state(sim, force, duration, point, message):
    before = sim.data.qpos.copy()
    with pytest.raises(ValueError, match=message):
        sim.apply_push(force, duration, point)
    assert not sim.push_active
    np.testing.assert_array_equal(sim.data.qpos, before)


@pytest.mark.parametrize("force", [np.zeros(17), np.full((6, 3), np.nan), np.zeros((3, 3)), [[np.inf] * 3] * 6])
def test_sim_command_rejects_garbage(force):
    with pytest.raises(ValueError, match="actuator command"):
        ActuatorCommand(force)


def test_sim_command_is_limited_to_thrust(sim, geom):
    sim.step(ActuatorCommand(np.full((6, 3), 1e6)))
    assert np.all(np.abs(sim.data.actuator_force[:18]) <= geom.leg.peak_thrust_n + 1e-9)


def test_sim_reset_unreachable_pose_raises_and_keeps_state(sim):
    _hold(sim, sim.geom, 0.1)
    before_time, before_qpos = sim.time_s, sim.data.qpos.copy()
    with pytest.raises(WorkspaceError, match="stroke"):
        sim.reset(body_pos_w_m=np.array([0.0, 0.0, 1.4]))
    with pytest.raises(ValueError, match="finite"):
        sim.reset(body_pos_w_m=np.array([np.nan, 0.0, 0.8]))
    assert sim.time_s == before_time
    np.testing.assert_array_equal(sim.data.qpos, before_qpos)


def test_sim_config_rejects_bad_timing():
    with pytest.raises(ValueError, match="whole number"):
        SimConfig(physics_dt_s=0.0015, control_dt_s=0.002)
    with pytest.raises(ValueError, match="physics_dt_s"):
        SimConfig(physics_dt_s=0.004, control_dt_s=0.002)


def test_sim_violent_push_rolls_the_robot_onto_its_body(sim, geom):
    """A 5 kN push for a second throws the robot over: the body touches the ground and it has fallen."""
    from backend.scenarios.common import has_fallen

    frame = _hold(sim, geom, 0.2)
    assert not frame.body_on_ground and not has_fallen(frame, geom)
    sim.apply_push([0.0, 5000.0, 0.0], 1.0, [0.0, 0.0, 0.09])
    fallen = False
    for _ in range(10):
        frame = _hold(sim, geom, 0.2)
        fallen = fallen or has_fallen(frame, geom)
    assert fallen
