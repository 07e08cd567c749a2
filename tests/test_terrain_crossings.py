"""`hexapod scenario terrain --gait auto` across the rough bundled scans (rubble, bricks), to the far edge
without a fall. (The stairs, the gap and the ramp: test_auto_gait.py; a file each half, for the two
test workers.)"""

from pathlib import Path

import pytest

from backend.scenarios.terrain_walk import TerrainWalkSpec, run_terrain_walk

TERRAINS = Path(__file__).parents[1] / "static" / "terrains"


@pytest.mark.parametrize(
    ("name", "gait"),
    [
        # before the adapter compared with the planned margin, every swing that would mend a foot left
        # behind on the bricks was put down the tick it lifted ("stepping 0.15 m into the push"): 1.59 m in 192 s
        ("bricks.laz", "one-by-one"),
        ("rubble.pcd", "quadruped"),
    ],
)
def test_terrain_crossing_in_auto_reaches_the_far_edge(geom, name, gait):
    summary = run_terrain_walk(geom, TerrainWalkSpec(terrain=TERRAINS / name))
    assert not summary["fell"] and summary["reached_far_edge"], summary
    assert gait in [c["to"] for c in summary["gait_changes"]], summary["gait_changes"]
