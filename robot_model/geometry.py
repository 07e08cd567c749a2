"""Reference geometry and masses of the hexapod: the one source of truth.

Every dimension and mass the kinematics, the mass model and the MuJoCo model
use is defined here (DESIGN.md section 3). Frames: body x forward, y left,
z up, origin at the hip-plane centre. Leg i's frame has its origin at U1 (the
hip joint of the UP chain) and orientation R_Ci = Rz(psi_i) Ry(tilt) Rx(90 deg).
Legs are indexed 0..5 in code (1..6 for people), clockwise seen from above,
starting front-left.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from robot_model.rotations import Array, rot_x, rot_y, rot_z

N_LEGS = 6
N_ACTUATORS_PER_LEG = 3
GRAVITY_MPS2 = 9.81
LEG_NAMES = ("front-left", "front-right", "middle-right", "rear-right", "rear-left", "middle-left")


def _vec(*values: float) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


@dataclass(frozen=True, kw_only=True)
class LegGeometry:
    """Dimensions of one UP-2UPS leg, in its leg frame (origin U1) and thigh frame.

    Chain 1 (UP): universal joint U1 (alpha about leg y, then beta about the
    rotated z), prismatic actuator along the rotated x; the thigh frame's origin
    lies ``up_home_length_m + q1`` along it. Chains 2 and 3 (UPS): universal
    joints on the body at ``ups_u_in_leg_m``, prismatic actuators, spherical
    joints on the thigh at ``ups_s_in_thigh_m``. Actuator extension q is
    length minus home length, in [0, stroke_m].
    """

    up_home_length_m: float = 0.577
    ups_home_length_m: float = 0.596
    stroke_m: float = 0.354
    foot_in_thigh_m: tuple[float, ...] = _vec(0.123, -0.029, 0.0)
    ups_u_in_leg_m: tuple[tuple[float, ...], ...] = (_vec(0.0, 0.200, 0.116), _vec(0.0, 0.200, -0.116))
    ups_s_in_thigh_m: tuple[tuple[float, ...], ...] = (_vec(0.0, 0.051, 0.029), _vec(0.0, 0.051, -0.029))
    cone_limit_rad: float = float(np.deg2rad(45.0))
    foot_radius_m: float = 0.03
    peak_thrust_n: float = 3300.0
    screw_speed_mps: float = 0.3
    screw_armature_kg: float = 40.0  # reflected rotor + screw inertia of a ball-screw drive

    def __post_init__(self) -> None:
        if self.foot_in_thigh_m[2] != 0.0:
            raise ValueError(
                "foot_in_thigh_m[2] must be 0: the closed-form IK assumes the foot in the thigh's x-y plane"
            )
        if min(self.up_home_length_m, self.ups_home_length_m, self.stroke_m, self.foot_radius_m) <= 0.0:
            raise ValueError("leg lengths, stroke and foot radius must be positive")
        if not 0.0 < self.cone_limit_rad < np.pi / 2:
            raise ValueError("cone_limit_rad must lie in (0, pi/2)")

    @cached_property
    def home_lengths_m(self) -> Array:
        """Fully retracted actuator lengths (3,) [m]."""
        return np.array([self.up_home_length_m, self.ups_home_length_m, self.ups_home_length_m])

    @cached_property
    def foot_in_thigh(self) -> Array:
        return np.array(self.foot_in_thigh_m)

    @cached_property
    def ups_u_in_leg(self) -> Array:
        """U2, U3 in the leg frame (2, 3) [m]."""
        return np.array(self.ups_u_in_leg_m)

    @cached_property
    def ups_s_in_thigh(self) -> Array:
        """S2, S3 in the thigh frame (2, 3) [m]."""
        return np.array(self.ups_s_in_thigh_m)

    def limb_constants(self, batch_ndim: int) -> tuple[tuple[Array, Array], tuple[Array, Array, Array]]:
        """S2/S3 (y, z) in the thigh and U2/U3 (x, y, z) in the leg, each (2, 1 x batch_ndim), for broadcasting."""
        cache = self.__dict__.setdefault("_limb_constants", {})
        if batch_ndim not in cache:
            shape = (2,) + (1,) * batch_ndim
            s, u = self.ups_s_in_thigh, self.ups_u_in_leg
            cache[batch_ndim] = (
                (s[:, 1].reshape(shape), s[:, 2].reshape(shape)),
                tuple(u[:, k].reshape(shape) for k in range(3)),
            )
        return cache[batch_ndim]


@dataclass(frozen=True, kw_only=True)
class LegMasses:
    """Mass split of one leg (10 kg), each part with its own centre of mass.

    ``up_cylinder`` turns with U1 (COM on its axis), ``thigh`` (with the foot)
    moves with q1, each UPS limb is a cylinder hanging from its U joint and a
    rod hanging from its S joint, both with the COM on the limb axis.
    """

    up_cylinder_kg: float = 2.0
    up_cylinder_com_from_u_m: float = 0.30
    thigh_kg: float = 3.0
    thigh_com_in_thigh_m: tuple[float, ...] = _vec(-0.10, -0.010, 0.0)
    foot_kg: float = 0.10  # part of thigh_kg: the foot body carrying the F/T sensor
    ups_cylinder_kg: float = 1.5
    ups_cylinder_com_from_u_m: float = 0.20
    ups_rod_kg: float = 1.0
    ups_rod_com_from_s_m: float = 0.20

    def __post_init__(self) -> None:
        if not 0.0 < self.foot_kg < self.thigh_kg:
            raise ValueError("foot_kg must be positive and smaller than thigh_kg")

    @property
    def total_kg(self) -> float:
        return self.up_cylinder_kg + self.thigh_kg + 2.0 * (self.ups_cylinder_kg + self.ups_rod_kg)


@dataclass(frozen=True, kw_only=True)
class BodyGeometry:
    """Body: hip layout, leg orientations, stance, mass, sensors' mounts."""

    hip_in_body_m: tuple[tuple[float, ...], ...] = (
        _vec(0.172, 0.374, 0.0),
        _vec(0.172, -0.374, 0.0),
        _vec(0.0, -0.417, 0.0),
        _vec(-0.172, -0.374, 0.0),
        _vec(-0.172, 0.374, 0.0),
        _vec(0.0, 0.417, 0.0),
    )
    leg_azimuth_deg: tuple[float, ...] = _vec(30.0, -30.0, -90.0, -150.0, 150.0, 90.0)
    leg_tilt_deg: float = 70.0
    standing_height_m: float = 0.82  # hip plane above the ground
    foothold_xy_m: tuple[tuple[float, ...], ...] = (
        _vec(0.518, 0.518),
        _vec(0.518, -0.518),
        _vec(0.0, -0.691),
        _vec(-0.518, -0.518),
        _vec(-0.518, 0.518),
        _vec(0.0, 0.691),
    )
    shell_kg: float = 69.5
    shell_com_in_body_m: tuple[float, ...] = _vec(0.0, 0.0, 0.0)
    shell_half_size_m: tuple[float, ...] = _vec(0.36, 0.48, 0.09)  # inertia box and collision box
    lidar_kg: float = 0.5
    lidar_mount_in_body_m: tuple[float, ...] = _vec(0.40, 0.0, 0.14)
    imu_in_body_m: tuple[float, ...] = _vec(0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("hip_in_body_m", "leg_azimuth_deg", "foothold_xy_m"):
            if len(getattr(self, name)) != N_LEGS:
                raise ValueError(f"{name} needs {N_LEGS} entries")
        if self.standing_height_m <= 0.0 or self.shell_kg <= 0.0 or self.lidar_kg <= 0.0:
            raise ValueError("standing height and masses must be positive")

    @property
    def mass_kg(self) -> float:
        return self.shell_kg + self.lidar_kg


@dataclass(frozen=True, kw_only=True)
class RobotGeometry:
    """The whole robot: body, six identical legs (rotated copies), masses."""

    body: BodyGeometry = field(default_factory=BodyGeometry)
    leg: LegGeometry = field(default_factory=LegGeometry)
    leg_masses: LegMasses = field(default_factory=LegMasses)

    @cached_property
    def hip_in_body(self) -> Array:
        """U1 of each leg in the body frame (6, 3) [m]."""
        return np.array(self.body.hip_in_body_m)

    @cached_property
    def R_body_leg(self) -> Array:
        """Leg-frame orientations in the body frame, R_Ci = Rz(psi) Ry(tilt) Rx(90 deg), (6, 3, 3)."""
        tilt = np.deg2rad(self.body.leg_tilt_deg)
        return np.stack([rot_z(np.deg2rad(psi)) @ rot_y(tilt) @ rot_x(np.pi / 2) for psi in self.body.leg_azimuth_deg])

    @cached_property
    def R_leg_body(self) -> Array:
        """R_Ci^T, contiguous (6, 3, 3)."""
        return np.ascontiguousarray(self.R_body_leg.transpose(0, 2, 1))

    @cached_property
    def hip_in_leg(self) -> Array:
        """R_Ci^T b_i: each hip offset seen from its own leg frame (6, 3) [m]."""
        return (self.R_leg_body @ self.hip_in_body[..., None])[..., 0]

    @cached_property
    def nominal_feet_in_body(self) -> Array:
        """Foot-sphere centres of the nominal stance in the body frame (6, 3) [m].

        The hip plane stands ``standing_height_m`` above flat ground, so sphere
        centres sit one foot radius above it.
        """
        z = -(self.body.standing_height_m - self.leg.foot_radius_m)
        xy = np.array(self.body.foothold_xy_m)
        return np.column_stack([xy, np.full(N_LEGS, z)])

    @property
    def leg_mass_kg(self) -> float:
        return self.leg_masses.total_kg

    @property
    def total_mass_kg(self) -> float:
        return self.body.mass_kg + N_LEGS * self.leg_mass_kg

    @property
    def weight_n(self) -> float:
        return self.total_mass_kg * GRAVITY_MPS2


REFERENCE = RobotGeometry()
"""The reference robot of DESIGN.md section 3."""
