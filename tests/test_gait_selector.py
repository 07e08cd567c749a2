"""Rolling gait selection: terrain ahead and predicted margin -> gait, with hysteresis and reasons."""

import math
from pathlib import Path

import pytest

from backend.control.gait_selector import GaitSelector, SelectorConfig, terrain_rank
from backend.control.gaits import Gait
from backend.perception import build_elevation_map, load_cloud, terrain_ahead, terrain_metrics
from backend.perception.metrics import TerrainSummary

TERRAINS = Path(__file__).parents[1] / "static" / "terrains"


def _summary(step=0.0, slope_deg=0.0, rough=0.0, unknown=0.0):
    return TerrainSummary(
        cells=100, unknown_fraction=unknown, max_step_m=step, p95_step_m=step, max_slope_rad=math.radians(slope_deg),
        p95_slope_rad=math.radians(slope_deg), mean_roughness_m=rough, p95_roughness_m=rough,
        min_traversability=1.0, mean_traversability=1.0, untraversable_fraction=0.0, height_range_m=step,
    )  # fmt: skip


def test_gait_selector_ranks_terrain_by_its_worst_figure():
    cfg = SelectorConfig()
    assert terrain_rank(_summary(), cfg)[0] == 0
    assert terrain_rank(_summary(step=0.07), cfg) == (1, "step 0.07 m > 0.06")
    assert terrain_rank(_summary(step=0.02, slope_deg=25.0), cfg)[0] == 2
    assert terrain_rank(_summary(rough=0.015), cfg)[0] == 1
    assert terrain_rank(_summary(unknown=0.8), cfg) == (1, "80% of the ground ahead unknown")


def test_gait_selector_takes_a_more_stable_gait_at_once_and_goes_back_with_hysteresis():
    sel = GaitSelector(SelectorConfig(dwell_s=3.0))
    assert sel.update(0.0, _summary(), 0.9) == (Gait.TRIPOD, None)
    gait, reason = sel.update(1.0, _summary(step=0.07), 0.9)
    assert gait is Gait.QUADRUPED and "tripod -> quadruped: step 0.07 m > 0.06" in reason
    assert sel.update(2.0, _summary(), 0.9) == (Gait.QUADRUPED, None)  # within the dwell time
    assert sel.update(5.0, _summary(step=0.05), 0.9) == (Gait.QUADRUPED, None)  # above 75 % of the limit
    gait, reason = sel.update(5.0, _summary(step=0.03), 0.9)
    assert gait is Gait.TRIPOD and reason.startswith("auto: quadruped -> tripod")


def test_gait_selector_predicted_margin_asks_for_one_more_rank():
    sel = GaitSelector()
    gait, reason = sel.update(0.0, _summary(), 0.2)
    assert gait is Gait.QUADRUPED and "predicted margin 0.20 < 0.35" in reason
    gait, _ = sel.update(0.1, _summary(), 0.2)
    assert gait is Gait.ONE_BY_ONE
    assert sel.update(10.0, _summary(), 0.45)[0] is Gait.ONE_BY_ONE  # margin not yet above 0.35 + 0.15
    assert sel.update(10.0, _summary(), 0.6)[0] is Gait.QUADRUPED  # one rank at a time


def test_gait_selector_config_refuses_crossed_limits():
    with pytest.raises(ValueError, match="tripod_max_step_m must not exceed"):
        SelectorConfig(tripod_max_step_m=0.1, quadruped_max_step_m=0.05)


@pytest.mark.parametrize(
    ("file", "ahead_of_edge_m", "expected"),
    [("ramp.laz", 0.7, Gait.TRIPOD), ("rubble.pcd", 1.5, Gait.QUADRUPED), ("bricks.laz", 1.5, Gait.ONE_BY_ONE)],
)
def test_gait_selector_on_bundled_terrains(file, ahead_of_edge_m, expected):
    """The flat start of the ramp keeps the tripod; rubble (10-60 mm stones) asks for the quadruped,
    bricks up to 100 mm for one-by-one."""
    cloud = load_cloud(TERRAINS / file)
    metrics = terrain_metrics(build_elevation_map(cloud.points_m))
    x_min = metrics.elevation.extent_xy_m[0]
    ahead = terrain_ahead(metrics, (x_min + ahead_of_edge_m, 0.0, 0.0), start_m=0.3, length_m=0.6)
    gait, _ = GaitSelector().update(0.0, ahead, 0.9)
    assert gait is expected, ahead
