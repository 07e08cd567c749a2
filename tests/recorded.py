"""Test helper: a real walk (MuJoCo, the controller) recorded as ``hexapod scenario ... --record`` records it."""

from __future__ import annotations

from pathlib import Path

from backend.control.controller import Command
from backend.control.gaits import Gait
from backend.recording.scenario import ScenarioRecording
from backend.recording.writer import Recorder, RecordingLimits
from robot_model import REFERENCE
from tests.rig import Rig


def record_walk(path: Path, seconds: float, limits: RecordingLimits | None = None) -> Recorder:
    """A tripod walk at 0.1 m/s for ``seconds`` of simulated time, recorded to ``path`` (50 Hz states); the
    recorder, closed (for more, write with it before: pass ``limits`` for small chunks)."""
    rig = Rig(REFERENCE)
    command = Command(0.1, gait=Gait.TRIPOD)
    with Recorder(path, robot_id="hexapod", source="test", limits=limits, block=True) as recorder:
        record = ScenarioRecording(recorder, "walk", rig.sim, rig.controller)
        for _ in range(round(seconds / rig.controller.control_dt_s)):
            actuators, tel = rig.controller.step(rig.frame, command)
            rig.frame = rig.sim.step(actuators)
            record.tick(command, tel, rig.frame)
    return recorder
