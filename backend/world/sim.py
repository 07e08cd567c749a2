"""The simulated robot: MuJoCo world, standing reset, control-tick stepping, sensors, pushes.

This is the only module that knows MuJoCo's layout (qpos addresses, sensor
addresses, body and site ids); it hands the controller typed frames
(:class:`backend.frames.SensorFrame`) and takes :class:`ActuatorCommand`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from backend.frames import ACTUATOR_SHAPE, ActuatorCommand, PushRequest, SensorFrame
from backend.perception.start_poses import EXACT_ANGLES, EXACT_RINGS, foot_rest_heights
from backend.world.ground import GroundGrid, flat_ground
from backend.world.terrain import Brick
from robot_model.geometry import GRAVITY_MPS2, N_LEGS, RobotGeometry
from robot_model.kinematics import body_ik, check_reachable
from robot_model.mjcf import (
    PAYLOAD_BODY,
    PHYSICS_DT_S,
    RAY_GROUP,
    HeldObject,
    actuator_names,
    build_model,
    foot_site_names,
    loop_site_pairs,
    payload_grip_site_names,
    qpos_for_pose,
)
from robot_model.rotations import Array, mat_to_quat, quat_to_mat

CONTROL_DT_S = 0.002  # the embedded controller's servo cycle
FOOT_FORCE_NOISE_N = 8.0
_GEOM_TYPES = {  # MuJoCo geom types -> names in the robot description (docs/protocol.md)
    mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
    mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
    mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
    mujoco.mjtGeom.mjGEOM_BOX: "box",
    mujoco.mjtGeom.mjGEOM_MESH: "mesh",
}


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """Simulation timing: physics step and control tick (an integer number of physics steps)."""

    physics_dt_s: float = PHYSICS_DT_S
    control_dt_s: float = CONTROL_DT_S
    lidar_spindle_rate_rad_s: float = 0.0
    # White noise on each foot force channel [N]; a 6-axis sensor rated for kilonewtons reads
    # a few newtons of noise. The stability observer's Kalman filter is tuned for this.
    foot_force_noise_n: float = FOOT_FORCE_NOISE_N
    noise_seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.foot_force_noise_n) and self.foot_force_noise_n >= 0.0):
            raise ValueError("foot_force_noise_n must be a finite number >= 0")
        if not (0.0 < self.physics_dt_s <= self.control_dt_s):
            raise ValueError("need 0 < physics_dt_s <= control_dt_s")
        ratio = self.control_dt_s / self.physics_dt_s
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError("control_dt_s must be a whole number of physics steps")

    @property
    def substeps(self) -> int:
        return round(self.control_dt_s / self.physics_dt_s)


@dataclass
class _Push:
    force_w_n: Array
    point_body_m: Array
    end_time_s: float


class SimRobot:
    """The hexapod in MuJoCo, stepped one control tick at a time."""

    def __init__(
        self,
        geom: RobotGeometry,
        config: SimConfig | None = None,
        ground: GroundGrid | None = None,
        start_xy_yaw: tuple[float, float, float] | None = None,
        bricks: tuple[Brick, ...] = (),
        held: HeldObject | None = None,
    ) -> None:
        """``ground``: terrain (a heightfield and its ray mesh), None for the flat floor; ``bricks`` stand on
        the floor as static boxes (the reset footholds stay on the floor). The robot starts standing at
        ``start_xy_yaw`` (default: the origin, or the terrain's start); WorkspaceError when it cannot.
        ``held``: an object gripped by one or two feet (the carrying gaits' payload), held from the start."""
        self.geom = geom
        self.config = config or SimConfig()
        self.ground = ground
        self.bricks = tuple(bricks)
        self.held = held
        ground_spec = flat_ground() if ground is None else ground.mjcf()
        self.model = build_model(geom, ground_spec, [b.box() for b in self.bricks], held)
        self.model.opt.timestep = self.config.physics_dt_s
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._act_ids = np.array([m.actuator(n).id for n in actuator_names()])
        self._spindle_act = m.actuator("lidar_spindle").id
        self._spindle_qpos = m.joint("lidar_spindle").qposadr[0]
        self._torso = m.body("torso").id
        self._torso_geom = m.geom("torso_geom").id
        self._root_qpos = m.joint("root").qposadr[0]
        self._root_dof = m.joint("root").dofadr[0]
        self._foot_sites = np.array([m.site(n).id for n in foot_site_names()])
        self._loop_sites = np.array([[m.site(a).id, m.site(b).id] for a, b in loop_site_pairs()])
        self._force_adr = self._sensor_slices([f"leg{i + 1}_foot_force" for i in range(N_LEGS)])
        self._torque_adr = self._sensor_slices([f"leg{i + 1}_foot_torque" for i in range(N_LEGS)])
        self._imu_acc = self._sensor_slices(["imu_acc"])[0]
        self._imu_gyro = self._sensor_slices(["imu_gyro"])[0]
        self._imu_quat = self._sensor_slices(["imu_quat"])[0]
        foot_body = m.body("leg1_foot").id
        self._foot_weight_w = np.array([0.0, 0.0, m.body_mass[foot_body] * GRAVITY_MPS2])
        self._push: _Push | None = None
        self._spindle_rate_rad_s = self.config.lidar_spindle_rate_rad_s
        self._ray_groups = np.array([int(g == RAY_GROUP) for g in range(6)], dtype=np.uint8)
        self._rng = np.random.default_rng(self.config.noise_seed)
        self._body_masses = m.body_mass[1:].copy()
        self._payload: tuple[int, int, int, np.ndarray] | None = None  # body, qpos address, geom, grip site pairs
        if held is not None:
            grips = np.array([[m.site(a).id, m.site(b).id] for a, b in payload_grip_site_names(held)])
            body = m.body(PAYLOAD_BODY).id
            self._payload = (body, m.jnt_qposadr[m.body_jntadr[body]], m.geom("payload_geom").id, grips)
        self._com_history: tuple[Array | None, Array | None, Array] = (None, None, np.zeros((m.nbody - 1, 3)))
        if start_xy_yaw is None:
            start_xy_yaw = (0.0, 0.0, 0.0) if ground is None else ground.default_start_xy_yaw
        self.reset(*self.standing_pose(*start_xy_yaw))

    def _sensor_slices(self, names: list[str]) -> np.ndarray:
        """(n, dim) address table of equally sized sensors."""
        rows = []
        for name in names:
            sensor = self.model.sensor(name)
            adr, dim = int(sensor.adr[0]), int(sensor.dim[0])
            rows.append(np.arange(adr, adr + dim))
        return np.array(rows)

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    @property
    def total_mass_kg(self) -> float:
        return float(self.model.body_subtreemass[self._torso])

    def reset(
        self, body_pos_w_m: Array | None = None, body_rot_w: Array | None = None, *, time_s: float = 0.0
    ) -> SensorFrame:
        """Stand the robot: feet at the nominal footholds on the floor, body at the given pose.

        Defaults put the hip plane at the standing height above the origin; the clock restarts at
        ``time_s`` (a running service passes its current time, so time never goes back).
        Raises WorkspaceError (and keeps the current state) when the pose is
        unreachable from the nominal footholds.
        """
        if body_pos_w_m is None:
            p0, R0 = self.standing_pose(0.0, 0.0, 0.0)
        else:
            p0 = np.asarray(body_pos_w_m, float)
            R0 = np.eye(3) if body_rot_w is None else np.asarray(body_rot_w, float)
        if p0.shape != (3,) or R0.shape != (3, 3) or not (np.all(np.isfinite(p0)) and np.all(np.isfinite(R0))):
            raise ValueError("reset needs a finite body position (3,) and rotation (3, 3)")
        feet_w = self._footholds(p0[:2], R0)
        pose = body_ik(self.geom, p0, R0, feet_w)
        check_reachable(self.geom, pose)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = qpos_for_pose(self.model, p0, R0, pose)
        self.data.time = time_s
        self._push = None
        mujoco.mj_forward(self.model, self.data)
        if self._payload is not None:  # the object at its grip: its sites on the feet (the stand key, moved)
            body, adr, _, grips = self._payload
            d = self.data
            offset = d.xpos[body] - d.site_xpos[grips[0, 0]]  # from its first grip site, at the key's pose
            heading = R0[:2, :2] / max(float(np.linalg.norm(R0[:2, 0])), 1e-9)
            yaw = np.eye(3)
            yaw[:2, :2] = heading
            d.qpos[adr : adr + 3] = d.site_xpos[grips[0, 1]] + yaw @ offset
            d.qpos[adr + 3 : adr + 7] = mat_to_quat(yaw)
            mujoco.mj_forward(self.model, self.data)
        self._com_history = (None, None, self.data.xipos[1:].copy())
        return self.read()

    def _footholds(self, xy: Array, R0: Array) -> Array:
        """The nominal footholds around (x, y), turned with the body's heading, on the ground (6, 3) [m]."""
        heading = R0[:2, :2] / max(float(np.linalg.norm(R0[:2, 0])), 1e-9)
        feet = np.zeros((N_LEGS, 3))
        feet[:, :2] = np.asarray(xy, dtype=float) + self.geom.nominal_feet_in_body[:, :2] @ heading.T
        feet[:, 2] = self._sphere_rest_height_m(feet[:, :2])
        return feet

    def _sphere_rest_height_m(self, xy: Array) -> Array:
        """Centre height (n,) [m] of a foot sphere resting on the ground over (n, 2): the highest contact
        under it (:func:`backend.perception.start_poses.foot_rest_heights`). On a scanned heightfield the
        ground under the centre alone can lie centimetres below a neighbouring bump: a foot placed there
        starts inside the bump, and the robot bounces off its start."""
        return foot_rest_heights(self.ground_height_m, xy, self.geom.leg.foot_radius_m, EXACT_RINGS, EXACT_ANGLES)

    def set_spindle_rate(self, rate_rad_s: float) -> None:
        """Spin the LIDAR spindle (a velocity servo) at this rate from the next tick."""
        if not math.isfinite(rate_rad_s) or abs(rate_rad_s) > 2 * math.pi:
            raise ValueError(f"spindle rate must be finite and within one turn per second, got {rate_rad_s}")
        self._spindle_rate_rad_s = float(rate_rad_s)

    def ground_height_m(self, xy: Array) -> Array:
        """Height of the ground at points (..., 2) [m]."""
        if self.ground is None:
            return np.zeros(np.shape(xy)[:-1])
        return self.ground.height_at(xy)

    def standing_pose(self, x_m: float, y_m: float, yaw_rad: float) -> tuple[Array, Array]:
        """Level body at (x, y, yaw), its hip plane the standing height above the mean ground under the feet."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        R0 = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        feet = self._footholds(np.array([x_m, y_m]), R0)
        ground = float(np.mean(feet[:, 2])) - self.geom.leg.foot_radius_m
        return np.array([x_m, y_m, ground + self.geom.body.standing_height_m]), R0

    def cast_rays(self, origin_w_m: Array, directions_w: Array, max_range_m: float) -> Array:
        """Distance [m] along each unit direction (n, 3) from one origin to the ground (its ray mesh), NaN
        where nothing is hit within ``max_range_m``. Only the ground is seen, never the robot itself."""
        directions = np.ascontiguousarray(directions_w, dtype=float).reshape(-1, 3)
        n = len(directions)
        dist = np.empty(n)
        geom_ids = np.empty(n, dtype=np.int32)
        mujoco.mj_multiRay(
            self.model, self.data, np.asarray(origin_w_m, dtype=float), directions.ravel(), self._ray_groups, 1,
            -1, geom_ids, dist, None, n, max_range_m,
        )  # fmt: skip
        return np.where((geom_ids >= 0) & (dist >= 0.0) & (dist <= max_range_m), dist, np.nan)

    def apply_push(self, force_w_n: Array, duration_s: float, point_body_m: Array | None = None) -> None:
        """Push the body with a world-frame force [N] at a body-fixed point [m] for ``duration_s``.

        The point defaults to the body's centre of mass. Replaces any push in
        progress. Raises ValueError naming the problem (and changes nothing).
        """
        request = PushRequest(force_w_n, duration_s, point_body_m)
        problem = request.problem(self.geom.body.shell_half_size_m)
        if problem is not None:
            raise ValueError(problem)
        self._start_push(request)

    def _start_push(self, request: PushRequest) -> None:
        point = self.model.body_ipos[self._torso].copy() if request.point_body_m is None else request.point_body_m
        self._push = _Push(
            np.asarray(request.force_w_n, dtype=float), np.asarray(point, dtype=float), self.time_s + request.duration_s
        )

    def _update_push(self) -> None:
        xfrc = self.data.xfrc_applied[self._torso]
        if self._push is None:
            return
        if self.time_s >= self._push.end_time_s - 1e-12:
            xfrc[:] = 0.0
            self._push = None
            return
        R = self.data.xmat[self._torso].reshape(3, 3)
        point_w = self.data.xpos[self._torso] + R @ self._push.point_body_m
        xfrc[:3] = self._push.force_w_n
        xfrc[3:] = np.cross(point_w - self.data.xipos[self._torso], self._push.force_w_n)

    @property
    def push_active(self) -> bool:
        return self._push is not None

    def step(self, command: ActuatorCommand) -> SensorFrame:
        """Apply actuator forces for one control tick (``substeps`` physics steps) and read the sensors."""
        if command.push is not None:
            problem = command.push.problem(self.geom.body.shell_half_size_m)
            if problem is not None:
                raise ValueError(problem)
            self._start_push(command.push)
        limit = self.geom.leg.peak_thrust_n
        self.data.ctrl[self._act_ids] = np.clip(command.force_n.ravel(), -limit, limit)
        self.data.ctrl[self._spindle_act] = self._spindle_rate_rad_s
        for _ in range(self.config.substeps):
            self._update_push()
            mujoco.mj_step(self.model, self.data)
        self._com_history = (self._com_history[1], self._com_history[2], self.data.xipos[1:].copy())
        return self.read()

    def _multibody_zmp(self) -> Array | None:
        """Eq (23) from the bodies' centres of mass, accelerations by central differences over ticks.

        x_zmp = sum m_k ((z''_k + g) x_k - x''_k z_k) / sum m_k (z''_k + g); valid one tick ago.
        """
        older, previous, now = self._com_history
        if older is None:
            return None
        dt = self.config.control_dt_s
        acc = (now - 2.0 * previous + older) / (dt * dt)
        weight = self._body_masses * (acc[:, 2] + GRAVITY_MPS2)
        total = float(weight.sum())
        if total <= 1e-9:
            return None
        x = (weight @ previous[:, 0] - self._body_masses @ (acc[:, 0] * previous[:, 2])) / total
        y = (weight @ previous[:, 1] - self._body_masses @ (acc[:, 1] * previous[:, 2])) / total
        return np.array([x, y])

    def read(self) -> SensorFrame:
        """The sensors and ground truth at the current instant."""
        d = self.data
        site_rot = d.site_xmat[self._foot_sites].reshape(N_LEGS, 3, 3)
        # The force sensor reports the foot body's pull on the thigh; the ground's push on
        # the foot is its negative, less the foot's own weight (foot inertia neglected).
        force_local = d.sensordata[self._force_adr]
        torque_local = d.sensordata[self._torque_adr]
        foot_force = -np.einsum("nij,nj->ni", site_rot, force_local) + self._foot_weight_w
        if self.config.foot_force_noise_n > 0.0:
            foot_force += self._rng.normal(0.0, self.config.foot_force_noise_n, foot_force.shape)
        foot_torque = -np.einsum("nij,nj->ni", site_rot, torque_local)
        r, v = self._root_qpos, self._root_dof
        R = d.xmat[self._torso].reshape(3, 3)
        return SensorFrame(
            time_s=float(d.time),
            actuator_pos_m=d.actuator_length[self._act_ids].reshape(ACTUATOR_SHAPE).copy(),
            actuator_vel_mps=d.actuator_velocity[self._act_ids].reshape(ACTUATOR_SHAPE).copy(),
            foot_force_w_n=foot_force,
            foot_torque_w_nm=foot_torque,
            imu_acc_mps2=d.sensordata[self._imu_acc].copy(),
            imu_gyro_rad_s=d.sensordata[self._imu_gyro].copy(),
            imu_quat_wxyz=d.sensordata[self._imu_quat].copy(),
            body_pos_w_m=d.qpos[r : r + 3].copy(),
            body_quat_wxyz=d.qpos[r + 3 : r + 7].copy(),
            body_vel_w_mps=d.qvel[v : v + 3].copy(),
            body_angvel_w_rad_s=R @ d.qvel[v + 3 : v + 6],
            lidar_spindle_rad=float(d.qpos[self._spindle_qpos]),
            zmp_multibody_w_m=self._multibody_zmp(),
            body_on_ground=self._torso_touches(),
        )

    def _torso_touches(self) -> bool:
        contacts = self.data.contact
        if self.data.ncon == 0:
            return False
        return bool(np.any(contacts.geom[: self.data.ncon] == self._torso_geom))

    def foot_positions_w(self) -> Array:
        """Ground-truth foot-sphere centres (6, 3) [m]."""
        return self.data.site_xpos[self._foot_sites].copy()

    def loop_errors_m(self) -> Array:
        """Distance between the two halves of each of the 12 spherical joints (12,) [m]."""
        xpos = self.data.site_xpos
        return np.linalg.norm(xpos[self._loop_sites[:, 0]] - xpos[self._loop_sites[:, 1]], axis=1)

    def cog_w(self) -> Array:
        """Ground-truth whole-robot centre of mass (3,) [m]."""
        return self.data.subtree_com[self._torso].copy()

    def system_cog_w(self) -> Array:
        """Ground-truth centre of mass of everything that moves (3,) [m]: the robot and a held object."""
        return self.data.subtree_com[0].copy()

    def payload_grip_error_m(self) -> float:
        """Largest distance between a held object's grip sites and their feet [m] (0 without an object)."""
        if self._payload is None:
            return 0.0
        grips = self._payload[3]
        xpos = self.data.site_xpos
        return float(np.linalg.norm(xpos[grips[:, 0]] - xpos[grips[:, 1]], axis=1).max())

    def payload_on_ground(self) -> bool:
        """Whether the held object touches the ground (or anything of the world)."""
        if self._payload is None or self.data.ncon == 0:
            return False
        geoms = self.data.contact.geom[: self.data.ncon]
        return bool(np.any(geoms == self._payload[2]))

    def payload_pos_w(self) -> Array | None:
        """Centre of the held object (3,) [m], None without one."""
        return None if self._payload is None else self.data.xpos[self._payload[0]].copy()

    def body_rotation(self) -> Array:
        """Ground-truth body rotation matrix (3, 3)."""
        return quat_to_mat(self.data.qpos[self._root_qpos + 3 : self._root_qpos + 7])

    # ------------------------------------------------------------------ drawing

    def robot_description(self) -> list[dict]:
        """The robot's links in the order of :meth:`link_poses`, each with its geoms in the link frame.

        Geom entries: ``type`` (sphere | capsule | cylinder | box | mesh), ``pos_m`` and ``quat_wxyz`` in
        the link frame, ``rgba``, and the shape: ``radius_m`` (sphere), ``radius_m`` + ``half_length_m``
        along local z (capsule, cylinder), ``half_size_m`` (box), ``vertices_m`` + ``faces`` (mesh).
        """
        m = self.model
        links = []
        for body in range(1, m.nbody):  # body 0 is the world
            geoms = []
            for g in np.flatnonzero(m.geom_bodyid == body):
                kind = _GEOM_TYPES.get(mujoco.mjtGeom(int(m.geom_type[g])))
                if kind is None:
                    continue
                size = m.geom_size[g]
                entry: dict = {
                    "type": kind,
                    "pos_m": m.geom_pos[g].round(5).tolist(),
                    "quat_wxyz": m.geom_quat[g].round(6).tolist(),
                    "rgba": m.geom_rgba[g].astype(float).round(3).tolist(),
                }
                if kind == "sphere":
                    entry["radius_m"] = float(size[0])
                elif kind in ("capsule", "cylinder"):
                    entry["radius_m"], entry["half_length_m"] = float(size[0]), float(size[1])
                elif kind == "box":
                    entry["half_size_m"] = size.round(5).tolist()
                else:
                    mesh = int(m.geom_dataid[g])
                    v0, nv = int(m.mesh_vertadr[mesh]), int(m.mesh_vertnum[mesh])
                    f0, nf = int(m.mesh_faceadr[mesh]), int(m.mesh_facenum[mesh])
                    entry["vertices_m"] = m.mesh_vert[v0 : v0 + nv].round(5).tolist()
                    entry["faces"] = m.mesh_face[f0 : f0 + nf].tolist()
                geoms.append(entry)
            links.append({"name": m.body(body).name, "geoms": geoms})
        return links

    def link_poses(self) -> Array:
        """World pose of every robot link, (n_links, 7): position [m] and quaternion wxyz."""
        return np.hstack([self.data.xpos[1:], self.data.xquat[1:]])
