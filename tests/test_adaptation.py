"""The adapter's decisions, from hand-made stability estimates."""

from dataclasses import replace

import numpy as np
import pytest

from backend.control.adaptation import AdaptationConfig, Adapter
from backend.control.gaits import DEFAULT_PARAMS, Gait
from backend.control.stability import StabilityEstimate

WEIGHT_N = 1275.0


def _estimate(margin_predicted, total_force_n=WEIGHT_N):
    zeros = np.zeros(6)
    return StabilityEstimate(
        force_filtered_n=zeros,
        force_rate_n_per_s=zeros,
        force_next_n=zeros,
        force_predicted_n=zeros,
        contact=(True,) * 6,
        support_polygon_w_m=np.zeros((0, 2)),
        zmp_w_m=np.zeros(2),
        zmp_predicted_w_m=np.zeros(2),
        margin=0.9,
        margin_predicted=margin_predicted,
        reference_margin_m=0.5,
        total_force_n=total_force_n,
    )


def test_adaptation_low_margin_touches_down_and_switches_to_a_more_stable_gait():
    adapter = Adapter(WEIGHT_N, AdaptationConfig(hold_s=2.0))
    params = DEFAULT_PARAMS[Gait.TRIPOD]
    quiet = adapter.update(1.0, _estimate(0.8), Gait.TRIPOD, params, any_swing=True)
    assert not quiet.touch_down and quiet.gait is Gait.TRIPOD and quiet.message is None
    alarm = adapter.update(1.002, _estimate(0.1), Gait.TRIPOD, params, any_swing=True)
    assert alarm.touch_down and alarm.step_out and alarm.hold_swings
    assert alarm.gait is Gait.QUADRUPED
    assert alarm.params.body_height_m == pytest.approx(params.body_height_m - 0.05)
    assert "predicted margin 0.10 < 0.25" in alarm.message
    held = adapter.update(2.5, _estimate(0.9), Gait.TRIPOD, params, any_swing=False)
    assert held.gait is Gait.QUADRUPED and not held.hold_swings and held.message is None
    back = adapter.update(3.1, _estimate(0.9), Gait.TRIPOD, params, any_swing=False)
    assert back.gait is Gait.TRIPOD and "back to tripod" in back.message


def test_adaptation_holds_swings_only_for_a_moment_of_a_lasting_low_margin():
    """A margin that stays low is the stance's own: after ``swing_hold_s`` new swings may start again (to mend
    it), while the more stable gait stays; a new fall after a recovery holds them again."""
    adapter = Adapter(WEIGHT_N, AdaptationConfig(swing_hold_s=1.0))
    params = DEFAULT_PARAMS[Gait.TRIPOD]
    holds = [adapter.update(1.0 + k * 0.1, _estimate(0.18), Gait.TRIPOD, params, True) for k in range(15)]
    assert [a.hold_swings for a in holds] == [True] * 10 + [False] * 5
    assert all(a.touch_down for a in holds)  # swings under way are still put down
    assert all(a.gait is Gait.QUADRUPED for a in holds)
    adapter.update(2.6, _estimate(0.8), Gait.TRIPOD, params, False)
    assert adapter.update(2.7, _estimate(0.1), Gait.TRIPOD, params, False).hold_swings


def test_adaptation_a_low_margin_the_plan_chose_is_no_surprise():
    """The plan stands the COG at 0.22 of H: 0.18 is what it expects, not a fall; 0.1 below it is one."""
    adapter = Adapter(WEIGHT_N, AdaptationConfig(planned_slack=0.1))
    params = DEFAULT_PARAMS[Gait.ONE_BY_ONE]
    quiet = adapter.update(1.0, _estimate(0.18), Gait.ONE_BY_ONE, params, True, planned_margin=0.22)
    assert not quiet.touch_down and not quiet.hold_swings and not adapter.active
    alarm = adapter.update(1.002, _estimate(0.1), Gait.ONE_BY_ONE, params, True, planned_margin=0.22)
    assert alarm.touch_down and alarm.hold_swings and adapter.active
    assert "predicted margin 0.10 < 0.12 (measured 0.90, planned 0.22)" in alarm.message
    # a plan with room keeps the threshold: the slack never raises it
    adapter = Adapter(WEIGHT_N)
    assert adapter.update(1.0, _estimate(0.24), Gait.TRIPOD, params, True, planned_margin=0.9).touch_down
    assert not Adapter(WEIGHT_N).update(1.0, _estimate(0.26), Gait.TRIPOD, params, True, planned_margin=0.9).touch_down


def test_adaptation_off_unloaded_or_settling_does_nothing():
    params = DEFAULT_PARAMS[Gait.TRIPOD]
    off = Adapter(WEIGHT_N, AdaptationConfig(enabled=False))
    assert off.update(1.0, _estimate(0.0), Gait.TRIPOD, params, True).gait is Gait.TRIPOD
    adapter = Adapter(WEIGHT_N)
    assert not adapter.update(1.0, _estimate(0.0, total_force_n=100.0), Gait.TRIPOD, params, True).touch_down
    adapter.reset(5.0)
    assert not adapter.update(5.05, _estimate(0.0), Gait.TRIPOD, params, True).touch_down  # filter settling
    assert adapter.update(5.2, _estimate(0.0), Gait.TRIPOD, params, True).touch_down


def test_adaptation_config_bounds():
    with pytest.raises(ValueError, match="margin_threshold"):
        AdaptationConfig(margin_threshold=2.0)


def test_adaptation_gait_switch_keeps_the_operators_step_and_body_height():
    """On rubble the operator raises the step over the bricks: the more stable gait keeps that step height
    and body height (less the lowering); the period is the new gait's own."""
    adapter = Adapter(WEIGHT_N, AdaptationConfig(body_lowering_m=0.0))
    params = replace(DEFAULT_PARAMS[Gait.TRIPOD], step_period_s=2.5, step_height_m=0.09, body_height_m=0.83)
    alarm = adapter.update(1.0, _estimate(0.1), Gait.TRIPOD, params, any_swing=True)
    assert alarm.gait is Gait.QUADRUPED
    assert alarm.params.step_height_m == pytest.approx(0.09)
    assert alarm.params.body_height_m == pytest.approx(0.83)
    assert alarm.params.step_period_s == pytest.approx(DEFAULT_PARAMS[Gait.QUADRUPED].step_period_s)
