"""The compiled per-tick kernels against the numpy (or plain Python) functions that define them, on random inputs."""

import numpy as np
import pytest

from backend.control.cog_tracking import move_with_offset
from backend.control.compliance import (
    ComplianceConfig,
    ComplianceController,
    FootImpedance,
    desired_forces_n,
    largest_shares_n,
)
from backend.control.compliance_kernels import compliant_feet, desired_forces, largest_shares
from backend.control.gaits import Gait, LegPhase
from backend.control.planner import BodyVelocity, PlannedState
from backend.control.posture import PostureConfig, PostureController
from backend.control.servo import ServoConfig, servo_force, servo_gains, servo_kernel
from backend.control.stability import (
    ObserverConfig,
    StabilityObserver,
    convex_hull,
    filter_step,
    margin,
    zmp_from_forces,
)
from backend.control.stability_kernels import (
    ZMP_PREDICTED_PRESENT,
    ZMP_PRESENT,
    compiled_hull,
    compiled_margin,
    filter_forces,
    hull_of,
    support_margin,
)
from backend.control.trajectory import HoldTrajectory, LandingTrajectory, Quintic, SwingTrajectory
from backend.frames import ActuatorCommand
from backend.world.sim import SimConfig, SimRobot
from backend.world.sim_kernels import multibody_zmp
from robot_model import kernels
from robot_model.kinematics import actuator_rates, body_ik, cross, nominal_feet_in_leg_frames
from robot_model.leg import WorkspaceError, leg_fk
from robot_model.mass import cog_world
from robot_model.rotations import mat_to_rpy, quat_to_mat, rpy_to_mat


def _random_motion(geom, rng):
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m]) + rng.uniform(-0.05, 0.05, 3)
    R0 = rpy_to_mat(*rng.uniform(-0.15, 0.15, 2), rng.uniform(-np.pi, np.pi))
    feet = p0 + (geom.nominal_feet_in_body + rng.uniform(-0.06, 0.06, (6, 3))) @ R0.T
    return p0, R0, feet, rng.normal(0.0, 0.2, 3), rng.normal(0.0, 0.5, 3), rng.normal(0.0, 0.3, (6, 3))


def test_kernels_ik_rates_equal_body_ik_and_actuator_rates(geom, rng):
    constants = kernels.constants_of(geom.leg)
    for _ in range(200):
        p0, R0, feet, v0, w0, feet_vel = _random_motion(geom, rng)
        q, qd = np.empty((6, 3)), np.empty((6, 3))
        status = kernels.ik_rates(p0, R0, feet, v0, w0, feet_vel, geom.R_leg_body, geom.hip_in_leg, constants, q, qd)
        assert status == kernels.OK
        pose = body_ik(geom, p0, R0, feet)
        np.testing.assert_allclose(q, pose.q_m, rtol=0.0, atol=1e-14)
        np.testing.assert_allclose(qd, actuator_rates(geom, p0, R0, pose, v0, w0, feet, feet_vel), atol=1e-12)


def test_kernels_ik_rates_report_what_leg_ik_raises(geom):
    constants = kernels.constants_of(geom.leg)
    p0, R0, v0 = np.array([0.0, 0.0, geom.body.standing_height_m]), np.eye(3), np.zeros(3)
    on_axis = p0 + geom.hip_in_body  # every foot at its U1: inside the foot offset
    for feet, status, error in (
        (on_axis, kernels.OUT_OF_WORKSPACE, WorkspaceError),
        (np.full((6, 3), np.nan), kernels.NOT_FINITE, ValueError),
    ):
        with pytest.raises(error):
            body_ik(geom, p0, R0, feet)
        q, qd = np.empty((6, 3)), np.empty((6, 3))
        got = kernels.ik_rates(
            p0, R0, feet, v0, v0, np.zeros((6, 3)), geom.R_leg_body, geom.hip_in_leg, constants, q, qd
        )
        assert got == status
        with pytest.raises(error):
            kernels.raise_for_status(got, "foot")


def test_kernels_fk_equals_leg_fk(geom, rng):
    constants, guess = kernels.constants_of(geom.leg), nominal_feet_in_leg_frames(geom)
    for _ in range(100):
        p0, R0, feet, *_ = _random_motion(geom, rng)
        q = body_ik(geom, p0, R0, feet).q_m
        assert kernels.fk_feet_leg(q, guess, constants, 1e-12, 30, feet) == kernels.OK
        np.testing.assert_allclose(feet, leg_fk(q, geom.leg, guess), atol=1e-11)
    impossible = np.tile([3.0, 0.0, 0.0], (6, 1))  # a long UP limb the short UPS limbs cannot reach
    with pytest.raises(WorkspaceError):
        leg_fk(impossible, geom.leg, guess)
    assert kernels.fk_feet_leg(impossible, guess, constants, 1e-12, 30, feet) == kernels.OUT_OF_WORKSPACE


def test_kernels_cog_equals_cog_world(geom, rng):
    for _ in range(100):
        p0, R0, feet, *_ = _random_motion(geom, rng)
        want = cog_world(geom, p0, R0, body_ik(geom, p0, R0, feet))
        np.testing.assert_allclose(kernels.cog_world_of_feet(geom, p0, R0, feet), want, atol=1e-14)
    with pytest.raises(WorkspaceError):
        kernels.cog_world_of_feet(geom, p0, R0, np.tile(p0, (6, 1)) + geom.hip_in_body @ R0.T)


def test_kernels_place_feet_equals_rotation_formula(rng):
    for _ in range(50):
        quat = rng.normal(size=4) * 3.0  # not normalised: the kernel normalises like quat_to_mat
        ref_rot = rpy_to_mat(*rng.uniform(-1.0, 1.0, 3))
        body, ref, feet = rng.normal(size=3), rng.normal(size=3), rng.normal(size=(6, 3))
        out = np.empty((6, 3))
        kernels.place_feet(body, quat, feet, ref, ref_rot, out)
        np.testing.assert_allclose(out, body + ((feet - ref) @ ref_rot) @ quat_to_mat(quat).T, atol=1e-14)


def test_kernels_force_filter_equals_filter_step(geom, rng):
    observer = StabilityObserver(geom, ObserverConfig())
    cfg = observer.config
    x, quiet = rng.uniform(0.0, 300.0, (2, 6)), rng.uniform(0.0, 300.0, (2, 6))
    contact = rng.random(6) > 0.5
    for _ in range(300):
        z = rng.choice([0.0, 30.0, 200.0], 6) + rng.normal(0.0, 8.0, 6)  # touch-downs and lift-offs
        args = (observer.gain, observer.maneuver_gain, 0.002, observer.maneuver_threshold_n, cfg.contact_on_n)
        args += (cfg.contact_off_n, observer.horizon_ticks)
        want_x, want_quiet, want_contact, want_next, want_predicted = filter_step(x, quiet, contact, z, *args)
        out = [np.empty(6) for _ in range(4)]
        mask = filter_forces(x, quiet, contact, z, *args, *out)
        np.testing.assert_array_equal(x, want_x)
        np.testing.assert_array_equal(quiet, want_quiet)
        np.testing.assert_array_equal(contact, want_contact)
        np.testing.assert_array_equal(out[0], want_x[0])
        np.testing.assert_array_equal(out[2], want_next)
        np.testing.assert_array_equal(out[3], want_predicted)
        assert mask == sum(1 << leg for leg in range(6) if want_contact[leg])


@pytest.mark.parametrize("n", [0, 1, 2, 3, 4, 5, 6])
def test_kernels_hull_equals_convex_hull(rng, n):
    for trial in range(100):
        points = rng.uniform(-1.0, 1.0, (n, 2))
        if trial % 3 == 0 and n >= 3:  # duplicates and collinear points
            points[1] = points[0]
            points[2] = 0.5 * (points[0] + points[-1])
        hull = np.empty((max(n, 1), 2))
        count = hull_of(points, hull)
        np.testing.assert_array_equal(hull[:count], convex_hull(points))
        np.testing.assert_array_equal(compiled_hull(points), convex_hull(points))
        point, reference = rng.uniform(-1.0, 1.0, 2), float(rng.uniform(0.01, 0.5))
        assert compiled_margin(point, hull[:count], reference) == pytest.approx(margin(point, hull[:count], reference))


def test_kernels_support_margin_equals_numpy_margins(rng):
    for _ in range(300):
        feet = rng.uniform(-0.8, 0.8, (6, 3))
        contact = rng.random(6) > 0.3
        force, predicted = rng.uniform(-20.0, 300.0, 6), rng.uniform(-20.0, 300.0, 6)
        reference = float(rng.uniform(0.0, 0.3))
        hull, zmps = np.empty((6, 2)), np.empty((2, 2))
        n, flags, eta, eta_predicted = support_margin(feet, contact, force, predicted, reference, hull, zmps)
        want_hull = convex_hull(feet[contact, :2])
        np.testing.assert_array_equal(hull[:n], want_hull)
        for row, forces, flag, got in (
            (0, force, ZMP_PRESENT, eta),
            (1, predicted, ZMP_PREDICTED_PRESENT, eta_predicted),
        ):
            zmp = zmp_from_forces(feet[:, :2], np.where(contact, forces, 0.0))
            assert (zmp is not None) == bool(flags & flag)
            if zmp is not None:
                np.testing.assert_allclose(zmps[row], zmp, atol=1e-14)
            assert got == pytest.approx(margin(zmp, want_hull, reference), abs=1e-12)


def test_kernels_servo_equals_servo_force(rng):
    gains = servo_gains(ServoConfig(), 40.0, 3300.0)
    for _ in range(50):
        q, qd, q_ref, qd_ref = (rng.normal(0.0, 0.05, (6, 3)) for _ in range(4))
        force, error, saturated = np.empty((6, 3)), np.empty((6, 3)), np.empty((6, 3), dtype=bool)
        assert (
            servo_kernel(q, qd, q_ref, qd_ref, gains.kp_n_per_m, gains.kv_n_s_per_m, 3300.0, force, error, saturated)
            == 0
        )
        want = servo_force(q, qd, q_ref, qd_ref, gains)
        np.testing.assert_allclose(force, want, atol=1e-9)
        np.testing.assert_array_equal(saturated, np.abs(want) >= 3300.0)
        np.testing.assert_array_equal(error, q_ref - q)


def test_kernels_trajectories_write_what_they_return(rng):
    for _ in range(30):
        start, end = rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.5, 0.5, 3)
        duration = float(rng.uniform(0.2, 2.0))
        body = Quintic.through(*rng.normal(size=(6, 4)), duration)
        swings = [
            SwingTrajectory(start, end, 0.05, duration),
            SwingTrajectory(start, end, 0.05, duration, apex_z_m=max(start[2], end[2]) + 0.1),
            SwingTrajectory(start, end, 0.05, duration, over_line_m=0.04),
            LandingTrajectory(start, rng.normal(size=3), end, duration),
            HoldTrajectory(end),
        ]
        for t in np.linspace(-0.1, duration + 0.1, 23):
            state = np.empty((3, 4))
            body.write(float(t), state)
            np.testing.assert_allclose(state, np.array(body(float(t))), atol=1e-12)
            for swing in swings:
                pos, vel = np.empty(3), np.empty(3)
                swing.write(float(t), pos, vel)
                want_pos, want_vel = swing(float(t))
                np.testing.assert_allclose(pos, want_pos, atol=1e-12)
                np.testing.assert_allclose(vel, want_vel, atol=1e-12)


def test_kernels_sensor_read_equals_mujoco_arrays(geom):
    """The frame from SimRobot.read against MuJoCo's arrays read by name, with numpy."""
    sim = SimRobot(geom, SimConfig(foot_force_noise_n=0.0))
    for _ in range(20):
        frame = sim.step(ActuatorCommand(np.full((6, 3), 200.0)))
    m, d = sim.model, sim.data
    names = [f"leg{i + 1}_" for i in range(6)]
    site_rot = np.array([d.site(f"{n}foot").xmat.reshape(3, 3) for n in names])
    force_local = np.array([d.sensor(f"{n}foot_force").data for n in names])
    torque_local = np.array([d.sensor(f"{n}foot_torque").data for n in names])
    weight = np.array([0.0, 0.0, m.body_mass[m.body("leg1_foot").id] * 9.81])
    np.testing.assert_allclose(
        frame.foot_force_w_n, -np.einsum("nij,nj->ni", site_rot, force_local) + weight, atol=1e-9
    )
    np.testing.assert_allclose(frame.foot_torque_w_nm, -np.einsum("nij,nj->ni", site_rot, torque_local), atol=1e-9)
    lengths = [[d.actuator(f"leg{i + 1}_q{k + 1}").length[0] for k in range(3)] for i in range(6)]
    np.testing.assert_array_equal(frame.actuator_pos_m, lengths)
    np.testing.assert_array_equal(frame.body_pos_w_m, d.joint("root").qpos[:3])
    np.testing.assert_array_equal(frame.body_quat_wxyz, d.joint("root").qpos[3:])
    np.testing.assert_allclose(frame.body_angvel_w_rad_s, d.body("torso").xmat.reshape(3, 3) @ d.joint("root").qvel[3:])
    np.testing.assert_array_equal(frame.imu_quat_wxyz, d.sensor("imu_quat").data)
    torso = m.geom("torso_geom").id
    assert frame.body_on_ground == bool(np.any(d.contact.geom[: d.ncon] == torso))


def test_kernels_multibody_zmp_equals_eq23(rng):
    masses = rng.uniform(0.1, 10.0, 8)
    base = rng.normal(0.0, 0.2, (8, 3)) + np.array([0.0, 0.0, 0.5])
    older, previous, now = (base + rng.normal(0.0, 1e-6, (8, 3)) for _ in range(3))
    dt = 0.002
    acc = (now - 2.0 * previous + older) / dt**2
    weight = masses * (acc[:, 2] + 9.81)
    want = (weight @ previous[:, :2] - masses @ (acc[:, :2] * previous[:, 2:3])) / weight.sum()
    out = np.empty(2)
    assert multibody_zmp(older, previous, now, masses, dt, 9.81, out)
    np.testing.assert_allclose(out, want, atol=1e-9)
    drop = np.array([0.0, 0.0, 9.81 * dt**2])  # pulled down at 2 g: no ZMP
    assert not multibody_zmp(base, base - drop, base - 4.0 * drop, masses, dt, 9.81, out)


def _random_plan(geom, rng) -> PlannedState:
    p0, R0, feet, v0, w0, feet_vel = _random_motion(geom, rng)
    phases = tuple(rng.choice([LegPhase.STANCE, LegPhase.SWING], 6, p=[0.7, 0.3]))
    return PlannedState(
        time_s=0.0,
        body_pos_w_m=p0,
        body_yaw_rad=float(mat_to_rpy(R0)[2]),
        body_rot_w=R0,
        body_vel_w_mps=v0,
        body_angvel_w_rad_s=w0,
        feet_w_m=feet,
        feet_vel_w_mps=feet_vel,
        phases=phases,
        gait=Gait.TRIPOD,
        step_index=1,
        step_fraction=0.5,
        command=BodyVelocity(),
        landing=tuple(bool(b) for b in rng.random(6) > 0.7),
    )


def test_kernels_largest_shares_equal_largest_shares_n(geom, rng):
    for _ in range(200):
        feet = rng.uniform(-0.8, 0.8, (6, 2))
        sets = rng.random((int(rng.integers(1, 8)), 6)) > 0.4
        cog, total = rng.uniform(-0.2, 0.2, 2), float(rng.uniform(100.0, 2000.0))
        out = np.empty(6)
        largest_shares(feet, sets, sets[0], False, float(cog[0]), float(cog[1]), total, out)
        np.testing.assert_allclose(out, largest_shares_n(feet, cog, total, sets), rtol=1e-9, atol=1e-9)
        extra = rng.random(6) > 0.5
        largest_shares(feet, sets, extra, True, float(cog[0]), float(cog[1]), total, out)
        want = largest_shares_n(feet, cog, total, np.vstack([sets, extra]))
        np.testing.assert_allclose(out, want, rtol=1e-9, atol=1e-9)


def test_kernels_impedance_and_desired_forces_equal_numpy(rng):
    config = ComplianceConfig()
    numpy_block, kernel_block = FootImpedance(config, 0.002), FootImpedance(config, 0.002)
    for _ in range(300):
        error = rng.normal(0.0, 400.0, (6, 3))  # large enough to hit the offset limits
        want_offset, want_rate = numpy_block.update(error)
        offset, rate = kernel_block.step(error)
        np.testing.assert_allclose(offset, want_offset, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(rate, want_rate, rtol=1e-12, atol=1e-15)
    for _ in range(50):
        phases = tuple(rng.choice([LegPhase.STANCE, LegPhase.SWING, LegPhase.HELD], 6))
        measured, limit = rng.normal(0.0, 300.0, (6, 3)), rng.uniform(0.0, 300.0, 6)
        out = np.empty((6, 3))
        desired_forces(np.array([p is LegPhase.STANCE for p in phases]), measured, limit, out)
        np.testing.assert_array_equal(out, desired_forces_n(phases, measured, limit))
        desired_forces(np.array([p is LegPhase.STANCE for p in phases]), measured, np.full(6, np.nan), out)
        np.testing.assert_array_equal(out, desired_forces_n(phases, measured))


def test_kernels_load_sharing_equals_share_load(geom, rng):
    numpy_block, kernel_block = (ComplianceController(geom, ComplianceConfig(load_settle_s=0.004)) for _ in range(2))
    for _ in range(400):
        plan = _random_plan(geom, rng)
        force_z = rng.uniform(-20.0, 600.0, 6)
        contact = tuple(bool(b) for b in rng.random(6) > 0.2)
        want_load, want_rate = numpy_block.share_load(plan, force_z, contact)
        load, rate = kernel_block._share_load_compiled(plan, force_z, contact)
        np.testing.assert_allclose(load, want_load, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(rate, want_rate, rtol=1e-9, atol=1e-12)
    assert np.abs(kernel_block.load_offset_z_m).max() > 0.0  # the sharing ran


def test_kernels_posture_equals_its_numpy_definition(geom, rng):
    numpy_block, kernel_block = PostureController(PostureConfig()), PostureController(PostureConfig())
    for _ in range(300):
        plan = _random_plan(geom, rng)
        rpy = rng.normal(0.0, 0.1, 3)
        want = numpy_block.update_reference(plan, rpy).body_rot_w
        np.testing.assert_allclose(kernel_block.update(plan, rpy).body_rot_w, want, atol=1e-14)
        np.testing.assert_allclose(kernel_block.tilt_rad, numpy_block.tilt_rad, atol=1e-15)


def test_kernels_cross_equals_np_cross(rng):
    for shape_a, shape_b in [((3,), (3,)), ((6, 3), (6, 3)), ((3,), (6, 3)), ((4, 1, 3), (6, 3))]:
        a, b = rng.normal(size=shape_a), rng.normal(size=shape_b)
        np.testing.assert_allclose(cross(a, b), np.cross(a, b), atol=1e-15)


def test_kernels_clip_to_stroke(rng):
    q = rng.uniform(-0.1, 0.5, (6, 3))
    want = np.clip(q, 0.0, 0.354)
    assert kernels.clip_to_stroke(q, 0.354)
    np.testing.assert_array_equal(q, want)
    assert not kernels.clip_to_stroke(q, 0.354)


def test_kernels_compliant_feet_add_offsets_and_loads(rng):
    feet, feet_vel, offset, rate = (rng.normal(size=(6, 3)) for _ in range(4))
    load, load_rate = rng.normal(size=6), rng.normal(size=6)
    want_offset, want_rate = offset.copy(), rate.copy()
    want_offset[:, 2] += load
    want_rate[:, 2] += load_rate
    out, out_vel = np.empty((6, 3)), np.empty((6, 3))
    compliant_feet(feet, feet_vel, offset, rate, load, load_rate, out, out_vel)
    np.testing.assert_array_equal(offset, want_offset)
    np.testing.assert_array_equal(out, feet + want_offset)
    np.testing.assert_array_equal(out_vel, feet_vel + want_rate)


def test_kernels_cog_offset_moves_body_and_held_feet(rng):
    body, body_vel = rng.normal(size=3), rng.normal(size=3)
    feet, feet_vel = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    held, offset, rate = np.array([True, True, False, False, False, False]), rng.normal(size=2), rng.normal(size=2)
    outs = np.empty(3), np.empty(3), np.empty((6, 3)), np.empty((6, 3))
    move_with_offset(body, body_vel, feet, feet_vel, held, offset, rate, *outs)
    shift = np.array([*offset, 0.0])
    want_feet, want_vel = feet.copy(), feet_vel.copy()
    want_feet[held] += shift
    want_vel[held, :2] += rate
    np.testing.assert_array_equal(outs[0], body + shift)
    np.testing.assert_array_equal(outs[1], body_vel + np.array([*rate, 0.0]))
    np.testing.assert_array_equal(outs[2], want_feet)
    np.testing.assert_array_equal(outs[3], want_vel)
