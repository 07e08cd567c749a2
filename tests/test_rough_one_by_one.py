"""Issue #5 on 100 mm bricks: blind one-by-one (real MuJoCo). A file of its own, so that the second test
worker walks it while the first walks test_rough_terrain.py's 20 mm runs: together they were a quarter of
an hour on one worker of a loaded two-core machine."""

from backend.scenarios.rough import RoughSpec, run_rough


def test_rough_terrain_one_by_one_walks_over_100mm_bricks() -> None:
    """Issue #5: one-by-one handles bricks up to 100 mm. Blind, 1.5 m of the seeded field (3 m took 128 s,
    docs/performance.md): no fall, feet met bricks, the body stays level."""
    from backend.control.gaits import Gait
    from robot_model import REFERENCE

    summary, _ = run_rough(REFERENCE, RoughSpec(brick_height_m=0.10, gait=Gait.ONE_BY_ONE, distance_m=1.5))
    assert not summary["fell"]
    assert summary["distance_m"] >= 1.5
    assert summary["early_touchdowns"] >= 3  # onto bricks
    assert summary["max_body_tilt_deg"] < 3.0
