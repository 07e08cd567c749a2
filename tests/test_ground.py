"""Terrain in the simulated world: heightfield contact, ray-only mesh, standing on uneven ground."""

import numpy as np
import pytest

from backend.control.controller import Command, Controller
from backend.world.ground import GroundGrid
from backend.world.sim import SimRobot

STEP_M = 0.05


@pytest.fixture(scope="module")
def step_ground():
    """Flat at z = 0 for x < 1 m, a 5 cm step up beyond (3 m x 4 m at 2 cm)."""
    heights = np.zeros((201, 151))
    heights[:, 100:] = STEP_M  # x >= -1 + 100 * 0.02 = 1.0 m
    return GroundGrid.from_heights(heights, (-1.0, -2.0), 0.02)


def test_ground_height_is_bilinear_on_the_grid_and_floor_outside(step_ground):
    assert step_ground.height_at(np.array([0.5, 0.3])) == pytest.approx(0.0)
    assert step_ground.height_at(np.array([1.5, -1.0])) == pytest.approx(STEP_M)
    assert step_ground.height_at(np.array([0.99, 0.0])) == pytest.approx(STEP_M / 2)  # halfway up the ramp cell
    assert step_ground.height_at(np.array([10.0, 0.0])) == 0.0


def test_ground_unknown_cells_are_the_lowest_known_height():
    heights = np.full((10, 10), 0.1)
    heights[3:6, 3:6] = np.nan
    heights[0, 0] = -0.02
    grid = GroundGrid.from_heights(heights, (0.0, 0.0), 0.1)
    assert grid.filled_m[4, 4] == pytest.approx(-0.02) and grid.floor_z_m == pytest.approx(-0.02)


def test_ground_heightfield_data_follows_mujoco_layout(step_ground):
    ground = step_ground.mjcf()
    data, (rx, ry, top, base), pos = ground.hfield_data, ground.hfield_size, ground.hfield_pos
    assert data.shape == (201, 151) and data.min() == 0.0 and data.max() == 1.0
    assert (rx, ry, top) == pytest.approx((1.5, 2.0, STEP_M)) and base > 0
    assert pos == pytest.approx([0.5, 0.0, 0.0])


@pytest.mark.parametrize(
    ("heights", "resolution", "message"),
    [
        (np.zeros(10), 0.02, "2-D grid"),
        (np.full((4, 4), np.nan), 0.02, "no known height"),
        (np.full((4, 4), 1e5), 0.02, "wrong units"),
        (np.array([[0.0, 0.0], [0.0, 500.0]]), 0.02, "relief over 300 m"),
        (np.zeros((4, 4)), 0.0, "resolution"),
        (np.zeros((4, 4)), float("nan"), "resolution"),
        (np.zeros((1100, 1000)), 0.02, "cap"),
        (np.zeros((4, 4)), 5.0, "resolution"),
    ],
)
def test_ground_refuses_bad_grids(heights, resolution, message):
    with pytest.raises(ValueError, match=message):
        GroundGrid.from_heights(heights, (0.0, 0.0), resolution)


def test_ground_rays_hit_the_terrain_surface_not_the_robot(geom, step_ground, rng):
    sim = SimRobot(geom, ground=step_ground)
    origin = np.array([0.4, 0.0, 1.0])  # above the robot: rays pass through it to the ground
    directions = rng.normal(size=(500, 3))
    directions[:, 2] = -np.abs(directions[:, 2]) - 0.5
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    dist = sim.cast_rays(origin, directions, 20.0)
    hit = np.isfinite(dist)
    points = origin + dist[hit, None] * directions[hit]
    on_grid = (np.abs(points[:, 0] - 0.5) < 1.45) & (np.abs(points[:, 1]) < 1.95)
    assert on_grid.sum() > 300
    err = points[on_grid, 2] - step_ground.height_at(points[on_grid, :2])
    assert np.abs(err).max() < 1e-4
    up = sim.cast_rays(origin, np.array([[0.0, 0.0, 1.0]]), 20.0)
    assert np.isnan(up[0])


def test_ground_robot_is_placed_standing_on_uneven_ground_at_a_start_pose(geom, step_ground):
    """Straddling the step: the front feet on it, the others on the floor, loops closed, body level."""
    sim = SimRobot(geom, ground=step_ground)
    p0, R0 = sim.standing_pose(0.6, 0.0, 0.0)  # front feet (x = 1.12 m) on the step
    frame = sim.reset(p0, R0)
    feet = sim.foot_positions_w()
    assert feet[[0, 1], 2] == pytest.approx(STEP_M + geom.leg.foot_radius_m, abs=1e-6)
    assert feet[2:, 2] == pytest.approx(geom.leg.foot_radius_m, abs=1e-6)
    assert p0[2] == pytest.approx(geom.body.standing_height_m + STEP_M / 3)  # above the mean foothold
    assert sim.loop_errors_m().max() < 1e-6
    controller = Controller(geom)
    controller.reset(frame)
    for _ in range(1000):  # 2 s under the (blind, flat-ground) controller: it stays up and level
        actuators, telemetry = controller.step(frame, Command())
        frame = sim.step(actuators)
    assert not frame.body_on_ground and np.abs(telemetry.body_rpy_rad[:2]).max() < np.radians(2.0)


def test_ground_start_pose_turns_the_footholds_with_the_heading(geom):
    sim = SimRobot(geom)
    p0, R0 = sim.standing_pose(1.0, -2.0, np.pi / 2)
    sim.reset(p0, R0)
    feet = sim.foot_positions_w()
    expected = p0[:2] + geom.nominal_feet_in_body[:, :2] @ R0[:2, :2].T
    assert np.abs(feet[:, :2] - expected).max() < 1e-6


@pytest.mark.parametrize("name", ["ramp.laz", "rubble.pcd"])
def test_ground_robot_starts_at_rest_on_a_scanned_terrain(geom, name):
    """On a scanned (noisy) heightfield each foot sphere is placed resting on the highest ground under it,
    not on the ground under its centre: the robot does not bounce off its start, and all six feet carry."""
    from pathlib import Path

    from backend.scenarios.terrain_walk import start_pose
    from backend.world.ground import ground_from_file

    path = Path(__file__).parents[1] / "static" / "terrains" / name
    grid = ground_from_file(path.read_bytes(), path.name)
    sim = SimRobot(geom, ground=grid, start_xy_yaw=start_pose(grid, path))
    frame = sim.read()
    z0 = frame.body_pos_w_m[2]
    controller = Controller(geom)
    controller.reset(frame)
    rise = 0.0
    for _ in range(150):  # 0.3 s standing
        actuators, _ = controller.step(frame, Command())
        frame = sim.step(actuators)
        rise = max(rise, frame.body_pos_w_m[2] - z0)
    assert rise < 0.002
    assert frame.foot_force_w_n[:, 2].min() > 10.0  # every foot on the ground (the share among six stiff legs
    # hangs on millimetres: the heightfield collides on triangles, the placement samples it bilinearly)
