"""The auto gait in the controller loop: tripod on flat ground, a more stable gait on rubble, the stairs gait
near known stairs, with reasons. The walks across every bundled terrain (gap, stairs, ramp, bricks, rubble)
are ``make crossings`` (bench/crossings.py: each from its start and 4 cm to either side), out of the CI
suite for its 15 minutes."""

from pathlib import Path

from backend.control.controller import Command, Controller
from backend.control.gaits import Gait
from backend.control.stairs import StairProfile, stairs_near
from backend.perception import terrain_metrics
from backend.world.ground import ground_from_file
from backend.world.sim import SimRobot

TERRAINS = Path(__file__).parents[1] / "static" / "terrains"


def _walk(geom, sim, seconds, terrain=None, stairs=None):
    controller = Controller(geom)
    frame = sim.read()
    controller.reset(frame)
    controller.set_terrain(terrain)
    controller.set_stairs(stairs)
    gaits, events = [], []
    for _ in range(round(seconds / controller.control_dt_s)):
        actuators, tel = controller.step(frame, Command(0.1, auto_gait=True))
        frame = sim.step(actuators)
        gaits.append(tel.gait)
        events += [e for e in tel.events if e.kind == "gait"]
    return gaits, events, tel


def test_auto_gait_keeps_the_tripod_on_flat_ground(geom):
    gaits, events, tel = _walk(geom, SimRobot(geom), 4.0)
    assert set(gaits) == {Gait.TRIPOD} and tel.auto_gait and not events


def test_auto_gait_picks_a_more_stable_gait_on_rubble_and_says_why(geom):
    grid = ground_from_file((TERRAINS / "rubble.pcd").read_bytes(), "rubble.pcd")
    sim = SimRobot(geom, ground=grid, start_xy_yaw=(-0.6, 0.0, 0.0))  # the stones start ahead
    gaits, events, _ = _walk(geom, sim, 3.0, terrain_metrics(grid.elevation))
    assert Gait.QUADRUPED in gaits or Gait.ONE_BY_ONE in gaits
    assert events and "auto: tripod ->" in events[0].message and "step" in events[0].message


def _stairs_at(first_riser_x_m: float) -> StairProfile:
    risers = tuple(first_riser_x_m + 0.3 * k for k in range(4))
    return StairProfile((0.0, 0.0), 0.0, risers, (0.12,) * 4)


def test_auto_gait_stairs_near_is_a_window_around_the_risers():
    stairs, reach = _stairs_at(1.0), 0.6  # risers at 1.0 .. 1.9 m
    assert not stairs_near(stairs, (-0.05, 0.0), reach)  # the first riser 1.05 m ahead: beyond reach + 0.4
    assert stairs_near(stairs, (0.05, 0.0), reach)
    assert stairs_near(stairs, (1.5, 0.0), reach)  # on the flight
    assert stairs_near(stairs, (2.85, 0.0), reach) and not stairs_near(stairs, (2.95, 0.0), reach)  # behind
    assert not stairs_near(StairProfile((0.0, 0.0), 0.0, (), ()), (0.0, 0.0), reach)  # no stairs known


def test_auto_gait_takes_the_stairs_gait_near_known_stairs_and_says_why(geom):
    gaits, events, _ = _walk(geom, SimRobot(geom), 2.5, stairs=_stairs_at(0.8))  # front feet 0.3 m away
    assert gaits[-1] is Gait.STAIRS
    stairs_events = [e.message for e in events if "-> stairs" in e.message]
    assert stairs_events and "4 risers ahead (rise 0.12 m, run 0.30 m)" in stairs_events[0]
    far_gaits, far_events, _ = _walk(geom, SimRobot(geom), 1.5, stairs=_stairs_at(5.0))
    assert Gait.STAIRS not in far_gaits and not far_events
