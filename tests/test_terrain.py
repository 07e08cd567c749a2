"""Test terrain: seeded bricks, their ground truth, and the boxes in the MuJoCo world."""

import math

import mujoco
import numpy as np
import pytest

from backend.world.sim import SimRobot
from backend.world.terrain import Brick, BrickField, ground_height_m, scatter_bricks


def test_terrain_same_seed_same_bricks() -> None:
    a = scatter_bricks(BrickField(seed=3))
    assert a == scatter_bricks(BrickField(seed=3))
    assert a != scatter_bricks(BrickField(seed=4))
    assert len(a) == 24 and all(b.height_m == 0.02 for b in a)
    assert all(0.75 <= b.x_m <= 4.4 and abs(b.y_m) <= 0.95 for b in a)


def test_terrain_rubble_heights_spread_over_range() -> None:
    bricks = scatter_bricks(BrickField(height_m=0.06, rubble=True, count=400, seed=1))
    heights = np.array([b.height_m for b in bricks])
    assert heights.min() >= 0.002 and heights.max() <= 0.06
    assert np.mean(heights) == pytest.approx(0.03, abs=0.004)  # uniform on [0, 60 mm]


def test_terrain_ground_height_under_a_turned_brick() -> None:
    brick = Brick(1.0, 0.0, math.pi / 2, 0.24, 0.12, 0.05)  # turned: long side along y
    assert ground_height_m((brick,), (1.0, 0.11)) == 0.05
    assert ground_height_m((brick,), (1.07, 0.0)) == 0.0  # beyond its (now x-wise) 6 cm half width
    assert ground_height_m((), (1.0, 0.0)) == 0.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"height_m": -0.02}, "brick height"),
        ({"height_m": float("nan")}, "brick height"),
        ({"height_m": 3.0}, "brick height"),
        ({"count": -1}, "brick count"),
        ({"seed": -5}, "seed"),
        ({"x_range_m": (2.0, 1.0)}, "x_range_m"),
    ],
)
def test_terrain_rejects_bad_fields(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        BrickField(**kwargs)


def test_terrain_bricks_are_solid_in_mujoco(geom) -> None:
    """A ray from above stops on the brick's top; the robot still stands on the floor at reset."""
    brick = Brick(1.5, 0.2, 0.3, 0.24, 0.12, 0.04)
    sim = SimRobot(geom, bricks=(brick,))
    geomid = np.array([-1], dtype=np.int32)
    dist = mujoco.mj_ray(
        sim.model, sim.data, np.array([1.5, 0.2, 1.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid
    )
    assert 1.0 - dist == pytest.approx(0.04, abs=1e-9)
    assert sim.model.geom(int(geomid[0])).name.startswith("terrain_box")
    assert np.allclose(sim.foot_positions_w()[:, 2], geom.leg.foot_radius_m, atol=1e-6)
