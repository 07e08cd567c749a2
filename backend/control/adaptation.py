"""Margin-triggered adaptation: the rolling-planning reaction to a predicted loss of stability.

When the observer's predicted margin falls below a threshold (and below the
margin the plan itself expects, less a slack: a low margin the planner chose
is no surprise), the planner is
told to (1) put any swinging feet down at once and start no new swing for a
moment, (2) switch to the next more stable gait (tripod -> quadruped ->
one-by-one), lower the body and shorten the stride, and (3) hold that for a
while after the margin recovers, then return to the operator's gait. Every decision is an event with its reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from backend.control.gaits import DEFAULT_PARAMS, Gait, GaitParams
from backend.control.stability import StabilityEstimate
from backend.params import tunable, validate

SETTLE_S = 0.1  # after a reset the force filter settles before its margin is trusted
MIN_LOAD_FRACTION = 0.5  # feet carrying less than half the weight: not standing, nothing to adapt

MORE_STABLE = {
    Gait.TRIPOD: Gait.QUADRUPED,
    Gait.QUADRUPED: Gait.ONE_BY_ONE,
    Gait.ONE_BY_ONE: Gait.ONE_BY_ONE,
    Gait.STAIRS: Gait.STAIRS,  # unused: the controller does not consult the adapter on the stairs gait
}


@dataclass(frozen=True, kw_only=True)
class AdaptationConfig:
    enabled: bool = True
    margin_threshold: float = tunable(0.25, 0.05, 0.9, 0.05)
    hold_s: float = tunable(6.0, 0.5, 60.0, 0.5, "s")
    body_lowering_m: float = tunable(0.05, 0.0, 0.10, 0.01, "m")
    stride_scale: float = tunable(0.6, 0.2, 1.0, 0.05)
    # Below ``step_out_margin`` the landing feet aim ``step_out_m`` toward the ZMP's shift: a step into
    # the push. At the trigger threshold (the default) it steps out at once: measured, that survives
    # ~1.4x the push of no adaptation, against ~1.1x when it waits for 0.05. The swing's sideways
    # deceleration can briefly lift a support foot under a moderate push; the wider stance is worth it.
    step_out_m: float = tunable(0.15, 0.0, 0.3, 0.01, "m")
    step_out_margin: float = tunable(0.25, 0.0, 0.5, 0.01)
    # No new swing starts for this long after the margin falls low (a push passes); a margin that stays low
    # is the stance's own (a foot left behind on rubble), and only stepping mends it: measured, holding
    # swings for as long as the margin stayed low froze a robot standing at 0.18 for the rest of the run.
    # (Swings under way are still put down while it is low: without that, rubble seeds 4, 5 and 7 made
    # 1.8, 1.9 and 0.9 m instead of 2.6, 2.2 and 1.3.)
    swing_hold_s: float = tunable(1.0, 0.0, 5.0, 0.1, "s")
    # A margin the plan itself chose is no surprise: the planner may stand a body 5 cm inside its feet,
    # which on a ramp's six-leg stance is 0.2 of H. The margin counts as low only below the one of the
    # planned COG over the same feet less this much; measured on ramp.laz, the observer's predicted margin
    # stays within 0.03 of it while it walks, and every swing of the one-by-one gait was put down the tick
    # it lifted ("stepping 0.15 m into the push") for 60 s when the threshold alone decided.
    planned_slack: float = tunable(0.1, 0.0, 1.0, 0.01)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class Adaptation:
    """What the adapter asks of the planner this tick."""

    touch_down: bool  # put swinging feet down now
    step_out: bool  # ... and aim them into the push
    hold_swings: bool  # start no new swing: the predicted margin fell low less than ``swing_hold_s`` ago
    gait: Gait  # the gait to walk now (the operator's, or a more stable override)
    params: GaitParams
    message: str | None  # the reason, when the decision changed


class Adapter:
    """Watches the predicted margin and overrides the operator's gait while it is low."""

    def __init__(self, weight_n: float, config: AdaptationConfig | None = None) -> None:
        self.config = config or AdaptationConfig()
        self.weight_n = weight_n
        self._until_s = -1.0
        self._override: tuple[Gait, GaitParams] | None = None
        self._trust_from_s = SETTLE_S
        self._low_since_s = math.inf  # when the margin fell low (inf: it is not low)

    def reset(self, time_s: float = 0.0) -> None:
        self._until_s, self._override = -1.0, None
        self._trust_from_s = time_s + SETTLE_S
        self._low_since_s = math.inf

    @property
    def active(self) -> bool:
        return self._override is not None

    def update(
        self,
        time_s: float,
        estimate: StabilityEstimate,
        operator_gait: Gait,
        operator_params: GaitParams,
        any_swing: bool,
        planned_margin: float = 1.0,
    ) -> Adaptation:
        """The decision for this tick (see the module docstring). ``planned_margin``: the margin of the
        planned COG over the observer's support polygon (1 when not known)."""
        cfg = self.config
        trusted = time_s >= self._trust_from_s and estimate.total_force_n >= MIN_LOAD_FRACTION * self.weight_n
        threshold = min(cfg.margin_threshold, planned_margin - cfg.planned_slack)
        low = cfg.enabled and trusted and estimate.margin_predicted < threshold
        if not low:
            self._low_since_s = math.inf
        elif self._low_since_s == math.inf:
            self._low_since_s = time_s
        hold = low and time_s - self._low_since_s < cfg.swing_hold_s
        touch_down = low and any_swing
        severe = touch_down and estimate.margin_predicted < cfg.step_out_margin
        if low:
            self._until_s = time_s + cfg.hold_s
            if self._override is None:
                gait = MORE_STABLE[operator_gait]
                base = operator_params
                if gait != operator_gait:  # the new gait's own period; the heights stay the operator's (terrain)
                    base = replace(operator_params, step_period_s=DEFAULT_PARAMS[gait].step_period_s)
                params = replace(
                    base,
                    body_height_m=max(base.body_height_m - cfg.body_lowering_m, 0.70),
                    stride_limit_m=max(base.stride_limit_m * cfg.stride_scale, 0.05),
                )
                self._override = (gait, params)
                planned = f", planned {planned_margin:.2f}" if threshold < cfg.margin_threshold else ""
                message = (
                    f"predicted margin {estimate.margin_predicted:.2f} < {threshold:.2f} "
                    f"(measured {estimate.margin:.2f}{planned}): {operator_gait.value} -> {gait.value}, "
                    f"body -{cfg.body_lowering_m * 100:.0f} cm, stride x{cfg.stride_scale:.2f} for {cfg.hold_s:.0f} s"
                )
                return Adaptation(touch_down, severe, hold, gait, params, message)
            gait, params = self._override
            return Adaptation(touch_down, severe, hold, gait, params, None)
        if self._override is not None and time_s >= self._until_s:
            self._override = None
            message = (
                f"margin {estimate.margin:.2f} stayed above {cfg.margin_threshold:.2f} for {cfg.hold_s:.0f} s: "
                f"back to {operator_gait.value}"
            )
            return Adaptation(False, False, False, operator_gait, operator_params, message)
        if self._override is not None:
            return Adaptation(False, False, False, *self._override, None)
        return Adaptation(False, False, False, operator_gait, operator_params, None)
