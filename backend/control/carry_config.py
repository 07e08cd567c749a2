"""The carrying gaits' settings, phase tables and payloads (backend.control.carry)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from backend.control.carry_model import (
    PAYLOAD_ONE_HALF_SIZE_M,
    PAYLOAD_ONE_OFFSET_M,
    PAYLOAD_TWO_HALF_SIZE_M,
    PAYLOAD_TWO_OFFSET_M,
    TWO_LEGS,
    Payload,
)
from backend.control.gaits import PHASE_TABLES, Gait, PhaseTable, carry_one_table
from backend.params import tunable, validate

QUINTIC_PEAK_ACCEL = 10.0 / math.sqrt(3.0)  # a rest-to-rest quintic over d in T peaks at 5.77 d / T^2
STANCE_TOLERANCE_M = 0.01  # a walking foot this close to its carrying-stance foothold stands there
COG_SHIFT_DT_S = 0.04  # integration step of a COG shift (the control tick interpolates between samples)


@dataclass(frozen=True, kw_only=True)
class CarryConfig:
    """Tunables of the carrying gaits, their payloads and the take-up checks."""

    held_leg: int = 0  # carrying with one leg: which leg (index 0..5, legs 1..6) holds the object
    payload_one_kg: float = tunable(5.0, 0.0, 20.0, 0.5, "kg")
    payload_two_kg: float = tunable(15.0, 0.0, 30.0, 0.5, "kg")
    hold_lift_m: float = tunable(0.12, 0.04, 0.16, 0.01, "m")  # held feet this far above the ground
    # The COG this far inside the support polygon when a leg lifts. Measured: at 4 cm the farthest support
    # of a triangle carries ~25 N (its contact flickers and its foot slides); 7 cm is beyond the reach here.
    cog_margin_m: float = tunable(0.06, 0.0, 0.12, 0.005, "m")
    # taking up: further inside, so that every foot left down keeps a share of the load
    take_up_margin_m: float = tunable(0.08, 0.0, 0.15, 0.005, "m")
    # COG shifts: small ones with one leg held (the five-leg polygons are wide), large ones with two
    shift_period_one_s: float = tunable(0.6, 0.3, 4.0, 0.1, "s")
    shift_period_two_s: float = tunable(1.2, 0.4, 4.0, 0.1, "s")
    lift_period_s: float = tunable(1.5, 0.5, 4.0, 0.1, "s")
    # Before a walking leg swings it is unloaded: its foot rises this much, slowly, so that its load passes to
    # the others without a jolt (measured: a quick lift-off sent the ZMP ~5 cm toward the triangle's edge).
    unload_lift_m: float = tunable(0.01, 0.0, 0.03, 0.002, "m")
    unload_period_s: float = tunable(0.4, 0.1, 2.0, 0.05, "s")
    cog_gain_per_s: float = tunable(10.0, 0.0, 40.0, 1.0, "1/s")  # closed loop on the model COG
    # A long COG shift takes longer: its quintic's peak acceleration (5.77 d / T^2) stays below this, so the
    # ZMP leads the COM by at most a h / g (~2.5 cm). Measured: re-centring 27 cm in 1.2 s after a stop put
    # the ZMP on the front edge (the rear legs unloaded).
    shift_max_accel_mps2: float = tunable(0.3, 0.05, 2.0, 0.05, "m/s^2")
    # Carrying with two legs: the walking feet stand this much further forward relative to the body
    # (the payload pulls the COG forward; legs 3..6 alone have the middle feet's line as front edge):
    # The COG must go round the crossing of the support quadrilateral's diagonals, ~0.3 m behind the hips'
    # centre with the nominal footholds: beyond the body's reach over fixed feet (~0.2 m).
    two_middle_forward_m: float = tunable(0.25, 0.0, 0.35, 0.01, "m")
    two_rear_forward_m: float = tunable(0.35, 0.0, 0.45, 0.01, "m")
    # take-up checks (carry_refusal)
    level_tolerance_m: float = tunable(0.02, 0.005, 0.1, 0.005, "m")  # spread of the feet heights
    tilt_limit_deg: float = tunable(3.0, 0.5, 10.0, 0.5, "deg")
    min_margin: float = tunable(0.3, 0.0, 0.9, 0.05)  # measured margin needed to start a take-up
    rest_speed_mps: float = tunable(0.01, 0.001, 0.05, 0.001, "m/s")

    def __post_init__(self) -> None:
        validate(self)
        carry_one_table(self.held_leg)  # ValueError for a bad index

    def shift_period_s(self, gait: Gait, distance_m: float = 0.0) -> float:
        """A COG shift's duration: the gait's period, longer for a shift of ``distance_m`` that would accelerate
        more than ``shift_max_accel_mps2``."""
        period = self.shift_period_one_s if gait is Gait.CARRY_ONE else self.shift_period_two_s
        return max(period, math.sqrt(QUINTIC_PEAK_ACCEL * distance_m / self.shift_max_accel_mps2))


def phase_table(gait: Gait, config: CarryConfig) -> PhaseTable:
    """The phase table of a carrying gait (carrying with one leg holds ``config.held_leg``)."""
    if gait is Gait.CARRY_ONE:
        return carry_one_table(config.held_leg)
    return PHASE_TABLES[gait]


def payload_for(gait: Gait, config: CarryConfig) -> Payload:
    """The object a carrying gait holds (what the mass model and the simulation both use)."""
    if gait is Gait.CARRY_ONE:
        return Payload(config.payload_one_kg, (config.held_leg,), PAYLOAD_ONE_OFFSET_M, PAYLOAD_ONE_HALF_SIZE_M)
    if gait is Gait.CARRY_TWO:
        return Payload(config.payload_two_kg, TWO_LEGS, PAYLOAD_TWO_OFFSET_M, PAYLOAD_TWO_HALF_SIZE_M)
    raise ValueError(f"{gait.value} is not a carrying gait")


# --- trajectories -------------------------------------------------------------------------------------
