"""Test helper: a simulated robot and its controller, stepped together in real MuJoCo."""

from backend.control.controller import Command, Controller
from backend.world.sim import SimRobot


class Rig:
    def __init__(self, geom, **controller_options):
        self.sim = SimRobot(geom)
        self.controller = Controller(geom, **controller_options)
        self.frame = self.sim.read()
        self.controller.reset(self.frame)

    def run(self, command: Command, seconds: float, then: Command | None = None):
        """Step ``seconds`` with ``command`` (``then`` after the first tick, for one-shot pushes).

        Returns the telemetry of every tick.
        """
        telemetry = []
        for _ in range(round(seconds / self.controller.control_dt_s)):
            actuators, tel = self.controller.step(self.frame, command)
            command = then or command
            self.frame = self.sim.step(actuators)
            telemetry.append(tel)
        return telemetry
