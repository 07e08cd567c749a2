"""`hexapod scenario terrain --gait auto` across the bundled brick field, to the far edge without a fall.
(The stairs, the gap and the ramp: test_auto_gait.py; a file of its own for the second test worker.)"""

from pathlib import Path

from backend.scenarios.terrain_walk import TerrainWalkSpec, run_terrain_walk

TERRAINS = Path(__file__).parents[1] / "static" / "terrains"


def test_terrain_crossing_in_auto_crosses_the_brick_field(geom):
    """Before the adapter compared with the planned margin, the swings that would mend a foot left behind
    among the bricks were put down the tick they lifted ("stepping 0.15 m into the push"): 1.59 of 2.62 m
    in 192 s."""
    summary = run_terrain_walk(geom, TerrainWalkSpec(terrain=TERRAINS / "bricks.laz"))
    assert not summary["fell"] and summary["reached_far_edge"], summary
    assert "one-by-one" in [c["to"] for c in summary["gait_changes"]], summary["gait_changes"]
