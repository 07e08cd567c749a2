"""Joint motion calculator: planned body and foot motion -> 18 actuator set-points and rates.

Position level: q = IK(body pose, feet) for every leg, support or swing
(eq 1 inverted). Rate level: eq (3) solved for the actuator rates,
q_i' = Jbar_i^-1 (p_i' - v0 - w0 x (p_i - p0)); a support foot has p_i' = 0,
which is eq (7). Both in one compiled kernel (robot_model.kernels.ik_rates, the
numpy definitions being robot_model.kinematics.body_ik and actuator_rates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.control.planner import PlannedState
from robot_model.geometry import RobotGeometry
from robot_model.kernels import clip_to_stroke, constants_of, ik_rates, raise_for_status
from robot_model.rotations import Array


@dataclass(frozen=True)
class JointTargets:
    q_ref_m: Array  # (6, 3) actuator extension set-points [m]
    qd_ref_mps: Array  # (6, 3) actuator rate set-points [m/s]
    clipped: bool  # a set-point had to be clipped to the stroke (the planner should prevent it)


class JointMotionCalculator:
    """Stateless block: one call per control tick."""

    def __init__(self, geom: RobotGeometry) -> None:
        self.geom = geom
        self._constants = constants_of(geom.leg)

    def reset(self) -> None:
        """No state to clear."""

    def update(self, plan: PlannedState) -> JointTargets:
        """Set-points of the plan's body pose and feet; raises WorkspaceError for feet no leg reaches."""
        geom = self.geom
        q, rates = np.empty((6, 3)), np.empty((6, 3))
        status = ik_rates(
            _f64(plan.body_pos_w_m),
            _f64(plan.body_rot_w),
            _f64(plan.feet_w_m),
            _f64(plan.body_vel_w_mps),
            _f64(plan.body_angvel_w_rad_s),
            _f64(plan.feet_vel_w_mps),
            geom.R_leg_body,
            geom.hip_in_leg,
            self._constants,
            q,
            rates,
        )
        raise_for_status(status, "planned foot position")
        clipped = clip_to_stroke(q, geom.leg.stroke_m)
        return JointTargets(q_ref_m=q, qd_ref_mps=rates, clipped=clipped)


def _f64(values: Array) -> Array:
    """The array as float64 (the kernel's type), without a copy when it already is."""
    return values if isinstance(values, np.ndarray) and values.dtype == np.float64 else np.asarray(values, float)
