"""The generated MuJoCo model agrees with robot_model."""

import mujoco
import numpy as np
import pytest

from robot_model.kinematics import body_ik
from robot_model.mass import cog_world
from robot_model.mjcf import actuator_names, build_model, foot_site_names, loop_site_pairs, qpos_for_pose, write_xml
from robot_model.rotations import rpy_to_mat


@pytest.fixture(scope="module")
def model():
    from robot_model import REFERENCE

    return build_model(REFERENCE)


def test_mjcf_structure(model, geom):
    slides = [a for a in actuator_names()]
    assert len(slides) == 18
    for name in slides:
        act = model.actuator(name)
        assert model.jnt_type[act.trnid[0]] == mujoco.mjtJoint.mjJNT_SLIDE
        np.testing.assert_allclose(act.ctrlrange, [-geom.leg.peak_thrust_n, geom.leg.peak_thrust_n])
        np.testing.assert_allclose(model.jnt_range[act.trnid[0]], [0.0, geom.leg.stroke_m])
    connects = [i for i in range(model.neq) if model.eq_type[i] == mujoco.mjtEq.mjEQ_CONNECT]
    assert len(connects) == 12
    sensor_types = {model.sensor(i).name: model.sensor_type[i] for i in range(model.nsensor)}
    for i in range(1, 7):
        assert sensor_types[f"leg{i}_foot_force"] == mujoco.mjtSensor.mjSENS_FORCE
        assert sensor_types[f"leg{i}_foot_torque"] == mujoco.mjtSensor.mjSENS_TORQUE
    assert {"imu_acc", "imu_gyro", "imu_quat"} <= set(sensor_types)
    assert model.joint("lidar_spindle").type == mujoco.mjtJoint.mjJNT_HINGE
    assert model.site("lidar").id >= 0
    assert model.geom("floor").type == mujoco.mjtGeom.mjGEOM_PLANE


def test_mjcf_mass_matches_robot_model(model, geom):
    assert model.body_subtreemass[model.body("torso").id] == pytest.approx(geom.total_mass_kg, abs=1e-9)


def test_mjcf_pose_closes_loops_and_matches_cog(model, geom, rng):
    data = mujoco.MjData(model)
    for _ in range(5):
        p0 = np.array([0.1, -0.2, 0.8]) + rng.uniform(-0.03, 0.03, 3)
        R0 = rpy_to_mat(*rng.uniform(-0.1, 0.1, 3))
        feet = p0 + geom.nominal_feet_in_body @ R0.T + rng.uniform(-0.04, 0.04, (6, 3))
        pose = body_ik(geom, p0, R0, feet)
        data.qpos[:] = qpos_for_pose(model, p0, R0, pose)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        for a, b in loop_site_pairs():
            assert np.linalg.norm(data.site(a).xpos - data.site(b).xpos) < 1e-12
        feet_mj = np.array([data.site(n).xpos for n in foot_site_names()])
        np.testing.assert_allclose(feet_mj, feet, atol=1e-12)
        np.testing.assert_allclose(data.subtree_com[model.body("torso").id], cog_world(geom, p0, R0, pose), atol=1e-12)


def test_mjcf_stand_keyframe_has_feet_on_floor(model, geom):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    mujoco.mj_forward(model, data)
    feet = np.array([data.site(n).xpos for n in foot_site_names()])
    np.testing.assert_allclose(feet[:, 2], geom.leg.foot_radius_m, atol=1e-12)
    assert data.qpos[2] == pytest.approx(geom.body.standing_height_m)


def test_mjcf_written_xml_loads(tmp_path, model, geom):
    path = tmp_path / "hexapod.xml"
    write_xml(geom, str(path))
    loaded = mujoco.MjModel.from_xml_path(str(path))
    assert (loaded.nq, loaded.nu, loaded.neq, loaded.nsensor) == (model.nq, model.nu, model.neq, model.nsensor)
    assert loaded.body_subtreemass[1] == pytest.approx(geom.total_mass_kg)
