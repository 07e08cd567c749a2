"""Joint motion calculator: planned body and foot motion -> 18 actuator set-points and rates.

Position level: q = IK(body pose, feet) for every leg, support or swing
(eq 1 inverted). Rate level: eq (3) solved for the actuator rates,
q_i' = Jbar_i^-1 (p_i' - v0 - w0 x (p_i - p0)); a support foot has p_i' = 0,
which is eq (7).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.control.planner import PlannedState
from robot_model.geometry import RobotGeometry
from robot_model.kinematics import actuator_rates, body_ik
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

    def reset(self) -> None:
        """No state to clear."""

    def update(self, plan: PlannedState) -> JointTargets:
        p0, R0 = plan.body_pos_w_m, plan.body_rot_w
        pose = body_ik(self.geom, p0, R0, plan.feet_w_m)
        rates = actuator_rates(
            self.geom, p0, R0, pose, plan.body_vel_w_mps, plan.body_angvel_w_rad_s, plan.feet_w_m, plan.feet_vel_w_mps
        )
        stroke = self.geom.leg.stroke_m
        q = pose.q_m
        clipped = not (q.min() >= 0.0 and q.max() <= stroke)
        if clipped:
            q = np.clip(q, 0.0, stroke)
        return JointTargets(q_ref_m=q, qd_ref_mps=rates, clipped=clipped)
