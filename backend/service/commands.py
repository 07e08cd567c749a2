"""The backend's commands: one parsed, checked command applied to the controller, the lease or the world.

:class:`CommandHandling` is a part of :class:`backend.service.backend.Backend`, split out by concept: its
methods run on the loop thread and use the backend's attributes (``config``, ``geom``, ``sim``, ``frame``,
``controller``, ``_command``, ``_lease``, ``_lidar``, ``_record``, ``_terrain``). Each returns an event message
(or None) or raises :class:`ProtocolError` with the refusal; nothing changes when it raises.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from backend.control.command import Command, validate_command
from backend.control.gaits import DEFAULT_PARAMS, Gait
from backend.loading.files import TerrainFileError, resolve_terrain_path
from backend.loading.index import documented_start
from backend.loading.worker import TerrainJob
from backend.service.lease import LeaseHeldError
from backend.wire import protocol
from backend.wire.protocol import ProtocolError


class CommandHandling:
    """How the backend applies each command (see the module docstring)."""

    config: Any
    geom: Any
    sim: Any
    frame: Any
    controller: Any
    _command: Command
    _lease: Any
    _lidar: Any
    _record: Any
    _terrain: Any
    _velocity_heard_s: float | None
    _velocity_stamp_s: float | None
    _reply_privately: Callable[[str, dict], None]

    def _apply(self, command: protocol.Cmd, received_s: float) -> str | None:
        """Apply one parsed command; returns an event message, or raises ProtocolError with the refusal."""
        if isinstance(command, protocol.EstopCmd):  # anyone with command rights may stop the robot
            self.controller.estop()
            self._command = dataclasses.replace(self._command, vx_mps=0.0, vy_mps=0.0, yaw_rate_rad_s=0.0)
            return f"e-stop by {command.operator}: motion frozen until reset"
        self._check_lease(command, received_s)
        if isinstance(command, protocol.LeaseCmd):
            return self._lease_message(command)
        if isinstance(command, protocol.RecordCmd):  # also while e-stopped: what happens next is worth a record
            toggle = self._record.start if command.action == "start" else self._record.stop
            return toggle(command.operator)
        if self.controller.estopped and not isinstance(command, protocol.ResetCmd):
            raise ProtocolError("e-stop is engaged: send reset first")
        if isinstance(command, protocol.VelocityCmd):
            return self._apply_velocity(command, received_s)
        if isinstance(command, protocol.GaitCmd):
            if command.requested is None:
                self._set(dataclasses.replace(self._command, auto_gait=True))
                return f"auto gait requested by {command.operator}: chosen from the terrain ahead and the margin"
            gait = command.requested
            refusal = self.controller.carry_refusal(gait)  # asked now, so that a later stop does not take it up
            if refusal is not None:
                raise ProtocolError(f"{gait.value} refused: {refusal}")
            self._set(dataclasses.replace(self._command, gait=gait, params=DEFAULT_PARAMS[gait], auto_gait=False))
            return f"gait {gait.value} requested by {command.operator}"
        if isinstance(command, protocol.ParamsCmd):
            gait = self._command.gait or Gait.TRIPOD
            current = self._command.params or DEFAULT_PARAMS[gait]
            try:
                params = dataclasses.replace(current, **command.values)
            except ValueError as err:
                raise ProtocolError(str(err)) from None
            self._set(dataclasses.replace(self._command, gait=gait, params=params))
            return f"{gait.value} parameters set: {command.values}"
        if isinstance(command, protocol.PushCmd):
            self._set(dataclasses.replace(self._command, push=command.request))
            return f"push {list(command.request.force_w_n)} N for {command.request.duration_s:g} s"
        if isinstance(command, protocol.ResetCmd):
            return self._reset(command)
        if isinstance(command, protocol.LidarCmd):
            return self._lidar_command(command)
        assert isinstance(command, protocol.TerrainCmd)
        try:  # checked here without opening anything; the worker opens it without blocking
            path = resolve_terrain_path(command.path, self.config.terrain_dirs, self._terrain.max_upload_bytes)
        except TerrainFileError as err:
            raise ProtocolError(f"terrain refused: {err}") from None
        operator = command.operator
        reply = lambda accepted, body: self._reply_privately(operator, {**body, "command": "terrain"})  # noqa: E731
        job = TerrainJob(path.name, None, path, documented_start(path), reply, operator)
        reason = self._terrain.submit(job)  # the outcome comes as a "terrain" or "refused" event
        if reason is not None:
            raise ProtocolError(reason)
        return f"loading terrain {path.name}"

    def _lidar_command(self, command: protocol.LidarCmd) -> str:
        if command.action == "stop":
            self._lidar.stop(self.sim)
            return f"LIDAR sweep stopped by {command.operator}"
        if self._lidar.active:
            raise ProtocolError("a LIDAR sweep is already running")
        self._lidar.start(self.sim, self.frame)
        half_turn_s = 180.0 / self._lidar.config.spindle_rate_deg_s
        return f"LIDAR sweep started by {command.operator} (half a spindle turn, {half_turn_s:.1f} s)"

    def _set(self, command: Command) -> None:
        reason = validate_command(command, self.geom)
        if reason is not None:
            raise ProtocolError(reason)
        self._command = command

    def _apply_velocity(self, command: protocol.VelocityCmd, received_s: float) -> None:
        if (
            command.stamp_s is not None
            and self._velocity_stamp_s is not None
            and command.stamp_s < self._velocity_stamp_s
        ):
            return None  # older than one already applied: arrived out of order
        was_moving = (self._command.vx_mps, self._command.vy_mps, self._command.yaw_rate_rad_s) != (0.0, 0.0, 0.0)
        self._set(
            dataclasses.replace(
                self._command, vx_mps=command.vx_mps, vy_mps=command.vy_mps, yaw_rate_rad_s=command.yaw_rate_rad_s
            )
        )
        self._velocity_heard_s, self._velocity_stamp_s = received_s, command.stamp_s
        if was_moving and (command.vx_mps, command.vy_mps, command.yaw_rate_rad_s) == (0.0, 0.0, 0.0):
            # an operator let go: stop as the deadman does (swinging feet land early), not at the step's end
            self.controller.halt(f"stop from {command.operator}")
        return None  # velocity commands stream at 10+ Hz: no event each

    def _reset(self, command: protocol.ResetCmd) -> str:
        position, rotation = self.sim.standing_pose(command.x_m, command.y_m, command.heading_rad)
        try:
            self.frame = self.sim.reset(position, rotation, time_s=self.frame.time_s)
        except ValueError as err:
            raise ProtocolError(f"reset refused: {err}") from None
        self._lidar.stop(self.sim)
        self.controller.reset(self.frame)
        self._command = Command()
        self._velocity_heard_s = self._velocity_stamp_s = None
        return f"reset by {command.operator}: standing at ({command.x_m:g}, {command.y_m:g}) m"

    def _check_lease(self, command: protocol.Cmd, received_s: float) -> None:
        if isinstance(command, protocol.LeaseCmd) and command.action == "release":
            return
        try:
            self._lease.claim(command.operator, received_s)
        except LeaseHeldError as err:
            raise ProtocolError(str(err)) from None

    def _lease_message(self, command: protocol.LeaseCmd) -> str | None:
        if command.action == "release":
            holder = self._lease.holder
            if holder is not None and holder != command.operator:
                raise ProtocolError(f"control is held by {holder!r}; only they can release it")
            released = self._lease.release(command.operator)
            return f"{command.operator} released control" if released else None
        return f"{command.operator} holds control" if command.action == "acquire" else None
