"""A headless scenario's run as a recording (``hexapod scenario ... --record FILE.mcap``): the same channels a
backend writes, made from the scenario's own controller and simulation.

The scenario calls :meth:`ScenarioRecording.tick` after each control tick; at the state rate of simulated time
(default 50 Hz, as the backend) it builds the ``state`` message exactly as the backend's publisher does
(:func:`backend.service.publishing.state_message`) and hands it to the recorder, with the tick's events. Log
times are the run's start (wall clock) plus simulated time, so a replay plays the run in simulated time
whatever speed it was computed at. The recorder blocks rather than drops: a scenario has no real-time tick.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from backend.control.command import limits as command_limits
from backend.control.controller import Controller, Telemetry
from backend.frames import SensorFrame
from backend.loading.worker import map_message
from backend.recording.channels import Topic
from backend.recording.tap import NO_RECORDING, Tap
from backend.service.publishing import Outgoing, event_message, state_message
from backend.wire import protocol
from backend.world.sim import SimRobot

DEFAULT_RATE_HZ = 50.0


def _status(command: Any) -> dict[str, Any]:
    """The loop's own state fields, as a scenario (no operators, no intake) has them."""
    return {
        "lidar": {"sweeping": False, "progress": 0.0},
        "velocity_request": {
            "vx_mps": command.vx_mps,
            "vy_mps": command.vy_mps,
            "yaw_rate_rad_s": command.yaw_rate_rad_s,
        },
    }


class ScenarioRecording:
    """The recording of one scenario run: ``rec = ScenarioRecording(tap, "push-recovery", sim, controller)``,
    then ``rec.tick(command, telemetry, frame)`` after every control tick."""

    def __init__(self, tap: Tap, scenario: str, sim: SimRobot, controller: Controller, *,
                 robot_id: str = "hexapod", rate_hz: float = DEFAULT_RATE_HZ) -> None:  # fmt: skip
        self._tap = tap
        self._robot_id = robot_id
        self._period_s = 1.0 / rate_hz
        self._sim, self._controller = sim, controller
        self._start_ns = time.time_ns()
        self._next_s = 0.0
        self._seq = 0
        config = {
            "v": protocol.PROTOCOL_VERSION,
            "robot_id": robot_id,
            "scenario": scenario,
            "state_rate_hz": rate_hz,
            "control_dt_s": controller.control_dt_s,
            "margin_threshold": controller.adapter.config.margin_threshold,
            "limits": command_limits(),
            "commands": [],
            "terrain_upload": False,
            "lidar_scan": False,
        }
        description = {"v": protocol.PROTOCOL_VERSION, "robot_id": robot_id, "links": sim.robot_description()}
        self._tap.put(Topic.CONFIG, protocol.encode(config), self._start_ns)
        self._tap.put(Topic.DESCRIPTION, protocol.encode(description), self._start_ns)
        ground = getattr(sim, "ground", None)  # a point-cloud terrain's grid; bricks and stairs are bodies
        self._tap.put(Topic.MAP, protocol.encode(map_message(ground, scenario if ground is not None else None)),
                      self._start_ns)  # fmt: skip

    def _ns(self, t_s: float) -> int:
        return self._start_ns + round(t_s * 1e9)

    def tick(self, command: Any, telemetry: Telemetry, frame: SensorFrame) -> None:
        """After one control tick: its events, and a state when one is due (simulated time)."""
        for e in telemetry.events:
            event = event_message(e.time_s, e.kind, e.message)
            self._tap.put(Topic.EVENTS, protocol.encode(event), self._ns(e.time_s))
        if frame.time_s + 1e-9 < self._next_s:
            return
        self._next_s += self._period_s
        self._seq += 1
        out = Outgoing(
            telemetry,
            frame,
            self._sim.link_poses(),
            np.array(self._controller.plan.feet_w_m, dtype=float),
            self._sim.cog_w(),
            _status(command),
        )
        state = protocol.encode(state_message(self._robot_id, self._seq, out))
        self._tap.put(Topic.STATE, state, self._ns(frame.time_s))


def scenario_recording(tap: Tap, scenario: str, sim: SimRobot, controller: Controller) -> ScenarioRecording | None:
    """A :class:`ScenarioRecording` on ``tap``, or None when nothing records (the scenario skips the calls)."""
    return None if tap is NO_RECORDING else ScenarioRecording(tap, scenario, sim, controller)
