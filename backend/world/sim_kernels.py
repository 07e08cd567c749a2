"""Compiled sensor read-out of the simulated robot (backend/world/sim.py), one call per control tick.

:func:`read_sensors` gathers what a :class:`backend.frames.SensorFrame` holds from
MuJoCo's arrays by address (the addresses are found once, by name, in
``SimRobot``) into two buffers whose rows are the frame's arrays; :func:`multibody_zmp`
is eq (23) from three ticks of body COM positions; :func:`touches` finds a geom
among the active contacts.
"""

from __future__ import annotations

from numba import njit
from numba import types as nt

from robot_model.kernels import IN1, IN2, OUT1, OUT2
from robot_model.rotations import Array

INT_IN1 = nt.Array(nt.int64, 1, "A", readonly=True)
INT_IN2 = nt.Array(nt.int64, 2, "A", readonly=True)
INT32_IN2 = nt.Array(nt.int32, 2, "A", readonly=True)

# read_sensors' buffers: rows of vectors (VECTOR_ROWS, 3) and of quaternions (2, 4)
ACTUATOR_POS, ACTUATOR_VEL, FOOT_FORCE, FOOT_TORQUE = 0, 6, 12, 18  # first rows of the (6, 3) blocks
IMU_ACC, IMU_GYRO, BODY_POS, BODY_VEL, BODY_ANGVEL = 24, 25, 26, 27, 28
VECTOR_ROWS = 29
IMU_QUAT, BODY_QUAT = 0, 1


@njit(
    nt.void(
        IN2,
        IN1,
        INT_IN2,
        INT_IN2,
        INT_IN1,
        nt.float64,
        IN2,
        IN1,
        IN1,
        INT_IN1,
        IN1,
        IN1,
        nt.int64,
        nt.int64,
        IN1,
        INT_IN1,
        OUT2,
        OUT2,
    ),
    cache=True,
    error_model="numpy",
)
def read_sensors(
    site_xmat: Array,
    sensordata: Array,
    force_adr: Array,
    torque_adr: Array,
    foot_sites: Array,
    foot_weight_z_n: float,
    noise_n: Array,
    actuator_length: Array,
    actuator_velocity: Array,
    actuator_ids: Array,
    qpos: Array,
    qvel: Array,
    root_qpos: int,
    root_dof: int,
    torso_xmat: Array,
    imu_adr: Array,
    vectors: Array,
    quats: Array,
) -> None:
    """Fill ``vectors`` (VECTOR_ROWS, 3) and ``quats`` (2, 4) at the rows named above.

    Foot wrench: the force sensor reports the foot body's pull on the thigh in the foot site's frame; the
    ground's push on the foot is its negative rotated to the world, less the foot's own weight (foot inertia
    neglected), plus ``noise_n`` (6, 3); the torque likewise, without weight or noise. The body's angular
    velocity is qvel's (body frame) rotated to the world by the torso's xmat (9,). ``imu_adr``: the first
    address of the accelerometer, gyro and quaternion sensors.
    """
    for leg in range(foot_sites.shape[0]):
        R = site_xmat[foot_sites[leg]]
        for a in range(3):
            force = torque = 0.0
            for b in range(3):
                force += R[3 * a + b] * sensordata[force_adr[leg, b]]
                torque += R[3 * a + b] * sensordata[torque_adr[leg, b]]
            vectors[FOOT_FORCE + leg, a] = -force + (foot_weight_z_n if a == 2 else 0.0) + noise_n[leg, a]
            vectors[FOOT_TORQUE + leg, a] = -torque
    for k in range(actuator_ids.shape[0]):
        vectors[ACTUATOR_POS + k // 3, k % 3] = actuator_length[actuator_ids[k]]
        vectors[ACTUATOR_VEL + k // 3, k % 3] = actuator_velocity[actuator_ids[k]]
    for a in range(3):
        vectors[IMU_ACC, a] = sensordata[imu_adr[0] + a]
        vectors[IMU_GYRO, a] = sensordata[imu_adr[1] + a]
        vectors[BODY_POS, a] = qpos[root_qpos + a]
        vectors[BODY_VEL, a] = qvel[root_dof + a]
        w = 0.0
        for b in range(3):
            w += torso_xmat[3 * a + b] * qvel[root_dof + 3 + b]
        vectors[BODY_ANGVEL, a] = w
    for a in range(4):
        quats[IMU_QUAT, a] = sensordata[imu_adr[2] + a]
        quats[BODY_QUAT, a] = qpos[root_qpos + 3 + a]


@njit(nt.boolean(INT32_IN2, nt.int64, nt.int64), cache=True, error_model="numpy")
def touches(contact_geoms: Array, ncon: int, geom: int) -> bool:
    """Whether ``geom`` is one of the two geoms of any of the first ``ncon`` contacts (ncon, 2)."""
    for c in range(ncon):
        if contact_geoms[c, 0] == geom or contact_geoms[c, 1] == geom:
            return True
    return False


@njit(nt.boolean(IN2, IN2, IN2, IN1, nt.float64, nt.float64, OUT1), cache=True, error_model="numpy")
def multibody_zmp(
    older: Array, previous: Array, now: Array, masses_kg: Array, dt_s: float, gravity_mps2: float, out: Array
) -> bool:
    """Eq (23) from the bodies' COMs (n, 3) at three ticks dt apart, accelerations by central differences:
    x_zmp = sum m_k ((z''_k + g) x_k - x''_k z_k) / sum m_k (z''_k + g), at the middle tick, into out (2,).
    False (out untouched) when the bodies' weight plus inertia does not point down."""
    total = sx = sy = 0.0
    inv_dt2 = 1.0 / (dt_s * dt_s)
    for k in range(masses_kg.shape[0]):
        ax = (now[k, 0] - 2.0 * previous[k, 0] + older[k, 0]) * inv_dt2
        ay = (now[k, 1] - 2.0 * previous[k, 1] + older[k, 1]) * inv_dt2
        az = (now[k, 2] - 2.0 * previous[k, 2] + older[k, 2]) * inv_dt2
        weight = masses_kg[k] * (az + gravity_mps2)
        total += weight
        sx += weight * previous[k, 0] - masses_kg[k] * ax * previous[k, 2]
        sy += weight * previous[k, 1] - masses_kg[k] * ay * previous[k, 2]
    if total <= 1e-9:
        return False
    out[0], out[1] = sx / total, sy / total
    return True
