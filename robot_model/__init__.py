"""The hexapod itself, pure numpy: geometry, UP-2UPS leg kinematics, whole-body
kinematics, mass model and COG Jacobian. The MuJoCo model generator lives in
:mod:`robot_model.mjcf` (the only module here that imports MuJoCo)."""

from robot_model.geometry import LEG_NAMES, N_LEGS, REFERENCE, RobotGeometry
from robot_model.leg import LegPose, WorkspaceError, leg_fk, leg_ik, leg_jacobian, leg_jacobian_inverse

__all__ = [
    "LEG_NAMES",
    "N_LEGS",
    "REFERENCE",
    "LegPose",
    "RobotGeometry",
    "WorkspaceError",
    "leg_fk",
    "leg_ik",
    "leg_jacobian",
    "leg_jacobian_inverse",
]
