"""The auto gait in the controller loop: tripod on flat ground, a more stable gait on rubble, with reasons."""

from pathlib import Path

from backend.control.controller import Command, Controller
from backend.control.gaits import Gait
from backend.ground import ground_from_file
from backend.perception import terrain_metrics
from backend.sim import SimRobot

TERRAINS = Path(__file__).parents[1] / "static" / "terrains"


def _walk(geom, sim, seconds, terrain=None):
    controller = Controller(geom)
    frame = sim.read()
    controller.reset(frame)
    controller.set_terrain(terrain)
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
