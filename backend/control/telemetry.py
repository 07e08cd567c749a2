"""What the controller reports each tick: a typed snapshot (backend.control.controller)."""

from __future__ import annotations

from dataclasses import dataclass

from backend.control.gaits import Gait, LegPhase
from backend.control.planner import BodyVelocity, PlannerEvent
from backend.control.stability import StabilityEstimate
from robot_model.rotations import Array


@dataclass(frozen=True)
class Telemetry:
    """A typed snapshot of one tick."""

    time_s: float
    gait: Gait
    command: BodyVelocity  # as applied by the planner to the current step
    body_pos_w_m: Array  # measured (3,)
    body_rpy_rad: Array  # measured (3,)
    planned_body_pos_w_m: Array
    planned_body_yaw_rad: float
    leg_phase: tuple[LegPhase, ...]
    contact: tuple[bool, ...]
    foot_force_z_n: Array  # (6,)
    q_ref_m: Array  # (6, 3)
    qd_ref_mps: Array  # (6, 3)
    tracking_error_m: Array  # (6, 3)
    servo_saturated: int  # actuators at the thrust limit this tick
    step_index: int
    stability: StabilityEstimate
    zmp_multibody_w_m: Array | None  # eq (23) from the simulator, one tick old
    adapting: bool  # the adapter overrides the operator's gait
    operator_gait: Gait
    events: tuple[PlannerEvent, ...]  # raised during this tick
    estopped: bool = False  # motion frozen by an emergency stop until reset
    compliance_offset_w_m: Array | None = None  # eq (18) dX per foot (6, 3) plus load sharing in z; None: off
    auto_gait: bool = False  # the gait is chosen by the rolling gait selection
