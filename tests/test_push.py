"""Push recovery, paper section 5.2, without adaptation (as in the paper's experiment)."""

import functools

import pytest

from backend.scenarios.push import PushSpec, run_pushes


@functools.cache
def _recovery():
    from robot_model import REFERENCE

    summary, _ = run_pushes(REFERENCE, PushSpec(adapt=False))
    return summary


def test_push_recovery_margins_fall_with_each_push():
    pushes = _recovery()["pushes"]
    assert len(pushes) == 3
    minima = [p["min_margin"] for p in pushes]
    assert minima[0] > minima[1] > minima[2]
    assert minima[2] == 0.0


def test_push_recovery_third_push_lifts_foot_3_and_robot_recovers():
    s = _recovery()
    first, second, third = s["pushes"]
    assert first["min_feet_in_contact"] == second["min_feet_in_contact"] == 3  # foot 3 holds on
    assert third["min_feet_in_contact"] <= 2
    assert third["foot3_min_force_n"] < 15.0
    assert not s["fell"] and s["recovered"]
    for push in s["pushes"]:
        assert push["recovery_time_s"] is not None and push["recovery_time_s"] < 2.0


def test_push_recovery_prediction_leads_the_measured_minimum():
    for push in _recovery()["pushes"][1:]:
        assert push["lead_time_s"] is not None and push["lead_time_s"] > 0.0


def test_push_spec_rejects_garbage():
    with pytest.raises(ValueError, match="one force per push time"):
        PushSpec(forces_n=(100.0,), times_s=(1.0, 2.0))
    with pytest.raises(ValueError, match=r"\[0, 5000\] N"):
        PushSpec(forces_n=(float("nan"), 1.0, 2.0))
    with pytest.raises(ValueError, match="increase"):
        PushSpec(times_s=(30.0, 20.0, 36.0))


def test_push_limit_with_adaptation_survives_at_least_1_3_times_more():
    """Bisect the largest 0.3 s sideways push with and without margin-triggered adaptation."""
    from backend.scenarios.push import push_limit
    from robot_model import REFERENCE

    without = push_limit(REFERENCE, adapt=False, low_n=600.0, high_n=2600.0, tolerance_n=60.0)
    with_adapt = push_limit(REFERENCE, adapt=True, low_n=600.0, high_n=2600.0, tolerance_n=60.0)
    assert without["max_survived_force_n"] >= 600.0
    assert with_adapt["max_survived_force_n"] >= 1.3 * without["max_survived_force_n"]
