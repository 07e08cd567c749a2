"""Generate the MuJoCo model of the hexapod from robot_model's geometry (mjSpec).

Never hand-edit the MJCF: it is written from :data:`robot_model.REFERENCE` (or
any RobotGeometry). Per leg i (1..6) the tree is

    torso -> leg{i}_up (hinges u1a about y, u1b about rotated z) -> leg{i}_thigh
          (slide q1 along x) -> leg{i}_foot (welded; F/T sensor site)
    torso -> leg{i}_ups{k}_cyl (hinges u{k}a, u{k}b) -> leg{i}_ups{k}_rod (slide q{k}), k = 2, 3

and each UPS rod's end is tied to the thigh by one ``connect`` equality (the
spherical joint S{k}). A held object (:class:`HeldObject`, the carrying gaits'
payload) is a free box welded to its first holding leg at the foot and, when
two feet hold it, tied to the second by a ``connect``: it is really carried and
loads the legs. The grip sits on the thigh, above the foot's F/T sensor, so
that the sensor measures the ground alone, held foot or not.
The 18 slides carry force actuators limited to the peak thrust; the joint servo
closes the position loop in the controller.
This is the only module of robot_model that imports MuJoCo.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from robot_model.geometry import GRAVITY_MPS2, N_LEGS, RobotGeometry
from robot_model.kinematics import body_ik
from robot_model.leg import LegPose
from robot_model.rotations import Array, mat_to_quat

PHYSICS_DT_S = 0.001  # DESIGN.md 7: 1 ms implicitfast is stable for this model
EQUALITY_SOLREF = (0.002, 1.0)  # loop-closure stiffness; 0.02 sags the body by ~2 mm
IMPRATIO = 10.0  # cuts foot creep from ~3 mm to ~1 mm per 10 s standing
FOOT_FRICTION = 1.0
LIDAR_SPINDLE_KV = 0.5  # N m s/rad: velocity servo of the LIDAR spindle
FLOOR_HALF_SIZE_M = 25.0
LIMB_RADIUS_M = 0.03  # visual radius of cylinders and rods, also used for their inertia

# Collision bits: feet and torso touch the world, never each other; a held object touches only the world.
_WORLD_BITS, _FOOT_BITS, _TORSO_BITS, _PAYLOAD_BITS = 1, 2, 4, 8
PAYLOAD_GRIP_SOLREF = (0.01, 1.0)  # a gripper is not a rigid joint: softer than the loop closures
PAYLOAD_BODY = "payload"


@dataclass(frozen=True)
class HeldObject:
    """A box of ``mass_kg`` held by the feet of ``legs`` (indices), its centre ``offset_body_m`` from the
    mean of those feet (body frame) at the standing pose."""

    mass_kg: float
    half_size_m: tuple[float, float, float]
    legs: tuple[int, ...]
    offset_body_m: tuple[float, float, float]


def payload_grip_site_names(obj: HeldObject) -> list[tuple[str, str]]:
    """(site on the object, foot site) per holding leg."""
    return [(f"payload_grip{leg + 1}", f"leg{leg + 1}_foot") for leg in obj.legs]


def joint_names(leg: int) -> dict[str, str]:
    """MuJoCo joint names of leg index 0..5 (named 1..6)."""
    n = leg + 1
    return {
        "u1a": f"leg{n}_u1a",
        "u1b": f"leg{n}_u1b",
        "q1": f"leg{n}_q1",
        "u2a": f"leg{n}_u2a",
        "u2b": f"leg{n}_u2b",
        "q2": f"leg{n}_q2",
        "u3a": f"leg{n}_u3a",
        "u3b": f"leg{n}_u3b",
        "q3": f"leg{n}_q3",
    }


def actuator_names() -> list[str]:
    """The 18 actuator names in controller order: leg 1 q1, q2, q3, leg 2 q1, ..."""
    return [f"leg{i + 1}_q{k}" for i in range(N_LEGS) for k in (1, 2, 3)]


def foot_site_names() -> list[str]:
    return [f"leg{i + 1}_foot" for i in range(N_LEGS)]


def loop_site_pairs() -> list[tuple[str, str]]:
    """(rod end, thigh point) site pairs of the 12 spherical joints, leg-major."""
    return [(f"leg{i + 1}_s{k}_rod", f"leg{i + 1}_s{k}_thigh") for i in range(N_LEGS) for k in (2, 3)]


def universal_angles(direction: Array) -> tuple[Array, Array]:
    """Angles (a, b) with Ry(a) Rz(b) e_x = direction (unit, (..., 3))."""
    return np.arctan2(-direction[..., 2], direction[..., 0]), np.arcsin(np.clip(direction[..., 1], -1.0, 1.0))


def joint_values(pose: LegPose) -> dict[str, float]:
    """Joint name -> value for a batched six-leg LegPose (angles in rad, slides in m)."""
    values: dict[str, float] = {}
    for i in range(N_LEGS):
        names = joint_names(i)
        values[names["u1a"]] = float(pose.alpha_rad[i])
        values[names["u1b"]] = float(pose.beta_rad[i])
        for k in range(3):
            values[names[f"q{k + 1}"]] = float(pose.q_m[i, k])
        for k in (2, 3):
            a, b = universal_angles(pose.limb_dirs[i, k - 2])
            values[names[f"u{k}a"]] = float(a)
            values[names[f"u{k}b"]] = float(b)
    return values


def _capsule_inertia(mass_kg: float, length_m: float, radius_m: float = LIMB_RADIUS_M) -> list[float]:
    """Diagonal inertia of a solid cylinder along x about its COM [kg m^2]."""
    axial = 0.5 * mass_kg * radius_m**2
    transverse = mass_kg * (3.0 * radius_m**2 + length_m**2) / 12.0
    return [axial, transverse, transverse]


def _set_inertial(body: mujoco.MjsBody, mass_kg: float, com: Array, inertia: list[float]) -> None:
    body.explicitinertial = True
    body.mass = float(mass_kg)
    body.ipos = np.asarray(com, dtype=float)
    body.inertia = np.asarray(inertia, dtype=float)


def _visual_capsule(
    body: mujoco.MjsBody, name: str, start: Array, end: Array, radius_m: float, rgba: list[float]
) -> None:
    geom = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[radius_m, 0.0, 0.0])
    geom.fromto = np.concatenate([np.asarray(start, dtype=float), np.asarray(end, dtype=float)])
    geom.contype = 0
    geom.conaffinity = 0
    geom.rgba = rgba


def _add_hinge_pair(body: mujoco.MjsBody, prefix: str, cone_limit_rad: float) -> None:
    for suffix, axis in (("a", [0.0, 1.0, 0.0]), ("b", [0.0, 0.0, 1.0])):
        body.add_joint(
            name=f"{prefix}{suffix}",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=axis,
            range=[-cone_limit_rad, cone_limit_rad],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        )


def _add_slide(body: mujoco.MjsBody, name: str, geom: RobotGeometry) -> None:
    body.add_joint(
        name=name,
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[1.0, 0.0, 0.0],
        range=[0.0, geom.leg.stroke_m],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        armature=geom.leg.screw_armature_kg,
    )


def _add_leg(spec: mujoco.MjSpec, torso: mujoco.MjsBody, geom: RobotGeometry, i: int) -> None:
    leg, masses, n = geom.leg, geom.leg_masses, i + 1
    names = joint_names(i)
    R_c, hip = geom.R_body_leg[i], geom.hip_in_body[i]
    quat_c = mat_to_quat(R_c)

    up = torso.add_body(name=f"leg{n}_up", pos=hip, quat=quat_c)
    _add_hinge_pair(up, f"leg{n}_u1", leg.cone_limit_rad)
    _set_inertial(
        up,
        masses.up_cylinder_kg,
        [masses.up_cylinder_com_from_u_m, 0, 0],
        _capsule_inertia(masses.up_cylinder_kg, 2 * masses.up_cylinder_com_from_u_m),
    )
    _visual_capsule(up, f"leg{n}_up_geom", [0, 0, 0], [leg.up_home_length_m - 0.05, 0, 0], 0.035, [0.3, 0.3, 0.35, 1])

    thigh = up.add_body(name=f"leg{n}_thigh", pos=[leg.up_home_length_m, 0.0, 0.0])
    _add_slide(thigh, names["q1"], geom)
    foot_pos = leg.foot_in_thigh
    thigh_rest_kg = masses.thigh_kg - masses.foot_kg
    thigh_rest_com = (
        masses.thigh_kg * np.array(masses.thigh_com_in_thigh_m) - masses.foot_kg * foot_pos
    ) / thigh_rest_kg
    _set_inertial(thigh, thigh_rest_kg, thigh_rest_com, _capsule_inertia(thigh_rest_kg, 0.45))
    _visual_capsule(thigh, f"leg{n}_thigh_geom", [-0.3, 0, 0], foot_pos, 0.025, [0.75, 0.55, 0.1, 1])
    for k, s_point in zip((2, 3), leg.ups_s_in_thigh, strict=True):
        thigh.add_site(name=f"leg{n}_s{k}_thigh", pos=s_point, size=[0.012, 0, 0])

    thigh.add_site(name=f"leg{n}_grip", pos=foot_pos, size=[0.01, 0, 0])  # a held object's grip, above the F/T
    foot = thigh.add_body(name=f"leg{n}_foot", pos=foot_pos)
    foot_inertia = 0.4 * masses.foot_kg * leg.foot_radius_m**2
    _set_inertial(foot, masses.foot_kg, [0, 0, 0], [foot_inertia] * 3)
    sphere = foot.add_geom(name=f"leg{n}_foot_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[leg.foot_radius_m, 0, 0])
    sphere.contype, sphere.conaffinity = _FOOT_BITS, _WORLD_BITS
    sphere.friction = [FOOT_FRICTION, 0.005, 0.0001]
    sphere.rgba = [0.1, 0.1, 0.1, 1]
    foot.add_site(name=f"leg{n}_foot", pos=[0, 0, 0], size=[0.01, 0, 0])

    for k, u_point in zip((2, 3), leg.ups_u_in_leg, strict=True):
        cyl = torso.add_body(name=f"leg{n}_ups{k}_cyl", pos=hip + R_c @ u_point, quat=quat_c)
        _add_hinge_pair(cyl, f"leg{n}_u{k}", leg.cone_limit_rad)
        _set_inertial(
            cyl,
            masses.ups_cylinder_kg,
            [masses.ups_cylinder_com_from_u_m, 0, 0],
            _capsule_inertia(masses.ups_cylinder_kg, 2 * masses.ups_cylinder_com_from_u_m),
        )
        _visual_capsule(cyl, f"leg{n}_ups{k}_cyl_geom", [0, 0, 0], [0.45, 0, 0], 0.028, [0.3, 0.3, 0.35, 1])
        rod = cyl.add_body(name=f"leg{n}_ups{k}_rod", pos=[leg.ups_home_length_m, 0.0, 0.0])
        _add_slide(rod, names[f"q{k}"], geom)
        _set_inertial(
            rod,
            masses.ups_rod_kg,
            [-masses.ups_rod_com_from_s_m, 0, 0],
            _capsule_inertia(masses.ups_rod_kg, 2 * masses.ups_rod_com_from_s_m, 0.015),
        )
        _visual_capsule(rod, f"leg{n}_ups{k}_rod_geom", [-0.4, 0, 0], [0, 0, 0], 0.015, [0.8, 0.8, 0.85, 1])
        rod.add_site(name=f"leg{n}_s{k}_rod", pos=[0, 0, 0], size=[0.012, 0, 0])
        spec.add_equality(
            name=f"leg{n}_s{k}",
            type=mujoco.mjtEq.mjEQ_CONNECT,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            name1=f"leg{n}_s{k}_rod",
            name2=f"leg{n}_s{k}_thigh",
            solref=list(EQUALITY_SOLREF),
        )

    for k in (1, 2, 3):
        act = spec.add_actuator(name=f"leg{n}_q{k}", target=names[f"q{k}"], trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-leg.peak_thrust_n, leg.peak_thrust_n]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-leg.peak_thrust_n, leg.peak_thrust_n]

    spec.add_sensor(
        name=f"leg{n}_foot_force",
        type=mujoco.mjtSensor.mjSENS_FORCE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=f"leg{n}_foot",
    )
    spec.add_sensor(
        name=f"leg{n}_foot_torque",
        type=mujoco.mjtSensor.mjSENS_TORQUE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=f"leg{n}_foot",
    )


def _add_torso(spec: mujoco.MjSpec, geom: RobotGeometry) -> mujoco.MjsBody:
    body = geom.body
    torso = spec.worldbody.add_body(name="torso", pos=[0, 0, body.standing_height_m])
    torso.add_freejoint(name="root")
    half = np.array(body.shell_half_size_m)
    inertia = (
        body.shell_kg
        / 3.0
        * np.array([half[1] ** 2 + half[2] ** 2, half[0] ** 2 + half[2] ** 2, half[0] ** 2 + half[1] ** 2])
    )
    _set_inertial(torso, body.shell_kg, body.shell_com_in_body_m, list(inertia))
    box = torso.add_geom(name="torso_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=half, pos=[0, 0, 0.0])
    box.contype, box.conaffinity = _TORSO_BITS, _WORLD_BITS
    box.rgba = [0.2, 0.4, 0.7, 1]
    torso.add_site(name="imu", pos=body.imu_in_body_m, size=[0.02, 0, 0])
    for sensor_type, name in (
        (mujoco.mjtSensor.mjSENS_ACCELEROMETER, "imu_acc"),
        (mujoco.mjtSensor.mjSENS_GYRO, "imu_gyro"),
        (mujoco.mjtSensor.mjSENS_FRAMEQUAT, "imu_quat"),
    ):
        spec.add_sensor(name=name, type=sensor_type, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="imu")

    lidar = torso.add_body(name="lidar", pos=body.lidar_mount_in_body_m)
    lidar.add_joint(name="lidar_spindle", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[1.0, 0.0, 0.0])
    _set_inertial(lidar, body.lidar_kg, [0, 0, 0], [1e-3, 1e-3, 1e-3])
    head = lidar.add_geom(name="lidar_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.05, 0.06, 0.0])
    head.contype = head.conaffinity = 0
    head.rgba = [0.9, 0.8, 0.1, 1]
    lidar.add_site(name="lidar", pos=[0.0, 0.0, 0.0], size=[0.01, 0, 0])
    spindle = spec.add_actuator(name="lidar_spindle", target="lidar_spindle", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    spindle.set_to_velocity(kv=LIDAR_SPINDLE_KV)
    return torso


def build_spec(geom: RobotGeometry) -> mujoco.MjSpec:
    """The hexapod on a flat floor as an mjSpec (compile it with ``spec.compile()``)."""
    spec = mujoco.MjSpec()
    spec.modelname = "hexapod_rescue"
    spec.compiler.degree = False  # every angle in this project is in radians
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.option.timestep = PHYSICS_DT_S
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.impratio = IMPRATIO
    spec.option.gravity = [0.0, 0.0, -GRAVITY_MPS2]
    spec.visual.global_.offwidth = 1280
    floor = spec.worldbody.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[FLOOR_HALF_SIZE_M, FLOOR_HALF_SIZE_M, 0.1]
    )
    floor.contype, floor.conaffinity = _WORLD_BITS, _WORLD_BITS | _FOOT_BITS | _TORSO_BITS
    floor.friction = [FOOT_FRICTION, 0.005, 0.0001]
    spec.worldbody.add_light(name="sun", pos=[0, 0, 5], dir=[0, 0, -1])
    torso = _add_torso(spec, geom)
    for i in range(N_LEGS):
        _add_leg(spec, torso, geom, i)
    return spec


Box = tuple[Sequence[float], Sequence[float], float]  # centre (3,), half sizes (3,), yaw about z [rad]


def add_boxes(spec: mujoco.MjSpec, boxes: Sequence[Box]) -> None:
    """Static boxes in the world (terrain such as bricks): feet and torso collide with them."""
    for i, (centre, half, yaw) in enumerate(boxes):
        box = spec.worldbody.add_geom(
            name=f"terrain_box{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), pos=list(centre)
        )
        box.quat = [np.cos(0.5 * yaw), 0.0, 0.0, np.sin(0.5 * yaw)]
        box.contype, box.conaffinity = _WORLD_BITS, _WORLD_BITS | _FOOT_BITS | _TORSO_BITS
        box.friction = [FOOT_FRICTION, 0.005, 0.0001]
        box.rgba = [0.7, 0.35, 0.25, 1]


def qpos_for_pose(model: mujoco.MjModel, p0: Array, R0: Array, pose: LegPose) -> Array:
    """Full qpos for a body pose and a six-leg pose (loops closed exactly)."""
    qpos = model.qpos0.copy()
    root = model.joint("root").qposadr[0]
    qpos[root : root + 3] = p0
    qpos[root + 3 : root + 7] = mat_to_quat(R0)
    for name, value in joint_values(pose).items():
        qpos[model.joint(name).qposadr[0]] = value
    return qpos


RAY_GROUP = 3  # geom group of the ray-only ground mesh (what the LIDAR sees)


@dataclass(frozen=True)
class Ground:
    """Terrain for the world: a heightfield (contact) and the same surface as a ray-only mesh (LIDAR).

    hfield_data (nrow, ncol) in [0, 1], rows along y with row 0 at -y; hfield_size (rx, ry, z_top,
    z_base) [m]; hfield_pos (3,) [m], the centre of its zero level; mesh_vertices (n, 3), mesh_faces
    (m, 3) in the world; floor_z_m: the flat floor around it.
    """

    hfield_data: Array | None  # None: no heightfield (the flat floor does the contact)
    hfield_size: tuple[float, float, float, float] | None
    hfield_pos: Array | None
    mesh_vertices: Array
    mesh_faces: Array
    floor_z_m: float = 0.0


def add_ground(spec: mujoco.MjSpec, ground: Ground) -> None:
    """Put the terrain in the world and lower the floor to its level."""
    if ground.hfield_data is not None:
        assert ground.hfield_size is not None and ground.hfield_pos is not None
        nrow, ncol = ground.hfield_data.shape
        data = np.asarray(ground.hfield_data, dtype=float).ravel().tolist()
        spec.add_hfield(name="terrain", nrow=nrow, ncol=ncol, size=list(ground.hfield_size), userdata=data)
        hfield = spec.worldbody.add_geom(
            name="terrain", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain", pos=list(ground.hfield_pos)
        )
        hfield.contype, hfield.conaffinity = _WORLD_BITS, _WORLD_BITS | _FOOT_BITS | _TORSO_BITS
        hfield.friction = [FOOT_FRICTION, 0.005, 0.0001]
        hfield.rgba = [0.55, 0.5, 0.45, 1]
    mesh = spec.add_mesh(name="terrain_rays")
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL  # a surface: no volume to speak of
    mesh.uservert = np.asarray(ground.mesh_vertices, dtype=float).ravel().tolist()
    mesh.userface = np.asarray(ground.mesh_faces, dtype=int).ravel().tolist()
    rays = spec.worldbody.add_geom(name="terrain_rays", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="terrain_rays")
    rays.contype = rays.conaffinity = 0
    rays.group = RAY_GROUP
    rays.rgba = [0.5, 0.5, 0.5, 0.01]  # mj_ray skips fully transparent geoms; group 3 is hidden in viewers
    rays.mass = 0.0
    spec.geom("floor").pos = [0.0, 0.0, ground.floor_z_m]


def add_held_object(spec: mujoco.MjSpec, model: mujoco.MjModel, stand_qpos: Array, obj: HeldObject) -> None:
    """Add ``obj`` at its grip on the standing robot (``model`` at ``stand_qpos``, compiled from ``spec``)."""
    data = mujoco.MjData(model)
    data.qpos[:] = stand_qpos
    mujoco.mj_kinematics(model, data)
    feet = [model.site(f"leg{leg + 1}_foot").id for leg in obj.legs]
    torso = model.body("torso").id
    R_torso = data.xmat[torso].reshape(3, 3)
    centre = data.site_xpos[feet].mean(axis=0) + R_torso @ np.array(obj.offset_body_m)
    body = spec.worldbody.add_body(name=PAYLOAD_BODY, pos=centre, quat=mat_to_quat(R_torso))
    body.add_freejoint(name="payload_free")
    half = np.array(obj.half_size_m)
    inertia = (
        obj.mass_kg
        / 3.0
        * np.array([half[1] ** 2 + half[2] ** 2, half[0] ** 2 + half[2] ** 2, half[0] ** 2 + half[1] ** 2])
    )
    _set_inertial(body, obj.mass_kg, [0.0, 0.0, 0.0], list(inertia))
    box = body.add_geom(name="payload_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half))
    box.contype, box.conaffinity = _PAYLOAD_BITS, _WORLD_BITS
    box.rgba = [0.85, 0.45, 0.15, 1]
    for k, ((grip, _), site, leg) in enumerate(zip(payload_grip_site_names(obj), feet, obj.legs, strict=True)):
        grip_on_leg = f"leg{leg + 1}_grip"  # on the thigh: the foot's F/T sensor measures the ground only
        R_site = data.site_xmat[site].reshape(3, 3)
        body.add_site(
            name=grip,
            pos=R_torso.T @ (data.site_xpos[site] - centre),
            quat=mat_to_quat(R_torso.T @ R_site),
            size=[0.015, 0, 0],
        )
        spec.add_equality(
            name=f"{grip}_eq",
            type=mujoco.mjtEq.mjEQ_WELD if k == 0 else mujoco.mjtEq.mjEQ_CONNECT,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            name1=grip,
            name2=grip_on_leg,
            solref=list(PAYLOAD_GRIP_SOLREF),
        )


def _spec_with_stand_key(
    geom: RobotGeometry, ground: Ground | None = None, boxes: Sequence[Box] = (), held: HeldObject | None = None
) -> mujoco.MjSpec:
    """The spec plus keyframe ``stand``: hip plane at standing height, feet on the nominal footholds
    (and the held object, if any, at its grip)."""
    spec = build_spec(geom)
    if ground is not None:
        add_ground(spec, ground)
    add_boxes(spec, boxes)
    model = spec.compile()
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    pose = body_ik(geom, p0, np.eye(3), p0 + geom.nominal_feet_in_body)
    if held is not None:
        add_held_object(spec, model, qpos_for_pose(model, p0, np.eye(3), pose), held)
        model = spec.compile()
    spec.add_key(name="stand", qpos=qpos_for_pose(model, p0, np.eye(3), pose))
    return spec


def build_model(
    geom: RobotGeometry, ground: Ground | None = None, boxes: Sequence[Box] = (), held: HeldObject | None = None
) -> mujoco.MjModel:
    """Compile the model, with the nominal stance as keyframe ``stand``, the terrain if any, ``boxes``, and
    the held object if any."""
    return _spec_with_stand_key(geom, ground, boxes, held).compile()


def write_xml(geom: RobotGeometry, path: str) -> None:
    """Write the generated MJCF (with the ``stand`` keyframe) for inspection."""
    spec = _spec_with_stand_key(geom)
    spec.compile()
    with open(path, "w", encoding="utf-8") as f:
        f.write(spec.to_xml())
