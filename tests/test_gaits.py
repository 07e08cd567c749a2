import pytest

from backend.control.gaits import DEFAULT_PARAMS, PHASE_TABLES, Gait, GaitParams, PhaseTable, max_speed_mps
from backend.params import bounds_of


@pytest.mark.parametrize(("gait", "duty"), [(Gait.TRIPOD, 1 / 2), (Gait.QUADRUPED, 2 / 3), (Gait.ONE_BY_ONE, 5 / 6)])
def test_gaits_duty_factors(gait, duty):
    assert PHASE_TABLES[gait].duty_factor == pytest.approx(duty)


def test_gaits_tripod_groups_and_quadruped_pairs():
    assert PHASE_TABLES[Gait.TRIPOD].steps == (frozenset({0, 2, 4}), frozenset({1, 3, 5}))
    for step in PHASE_TABLES[Gait.QUADRUPED].steps:
        assert len(step) == 2
    assert all(len(step) == 1 for step in PHASE_TABLES[Gait.ONE_BY_ONE].steps)


def test_gaits_table_rejects_leg_swinging_twice():
    with pytest.raises(ValueError, match="exactly once"):
        PhaseTable("bad", (frozenset({0, 1, 2}), frozenset({2, 3, 4, 5})))


def test_gaits_parse_names_and_rejects_garbage():
    assert Gait.parse("Tripod") is Gait.TRIPOD
    assert Gait.parse(" one-by-one ") is Gait.ONE_BY_ONE
    choices = "tripod, quadruped, one-by-one, carry-one, carry-two, stairs"
    with pytest.raises(ValueError, match=f"unknown gait 'gallop': choose one of {choices}"):
        Gait.parse("gallop")


def test_gaits_params_bounds_and_validation():
    assert set(bounds_of(GaitParams)) == {"step_period_s", "step_height_m", "stride_limit_m", "body_height_m"}
    for params in DEFAULT_PARAMS.values():
        assert isinstance(params, GaitParams)
    with pytest.raises(ValueError, match="step_height_m"):
        GaitParams(step_height_m=0.5)


def test_gaits_max_speed_is_the_stride_limit_over_the_stance_time():
    """Tripod: one stance step of 1.7 s for 0.32 m; one-by-one: five of 1.4 s."""
    assert max_speed_mps(Gait.TRIPOD, DEFAULT_PARAMS[Gait.TRIPOD]) == pytest.approx(0.32 / 1.7)
    assert max_speed_mps(Gait.ONE_BY_ONE, DEFAULT_PARAMS[Gait.ONE_BY_ONE]) == pytest.approx(0.32 / 7.0)
    slow = GaitParams(step_period_s=2.0, stride_limit_m=0.2)
    assert max_speed_mps(Gait.QUADRUPED, slow) == pytest.approx(0.2 / 4.0)
