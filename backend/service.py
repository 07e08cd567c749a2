"""The backend service: the simulated robot and its controller in a real-time loop that speaks Zenoh.

One loop thread is the single writer of the simulation and the controller.
Zenoh callbacks only append raw messages to an inbox (a bounded deque); the
loop drains it once per tick, parses and validates every command (a refusal
is an event that says why), steps controller and simulation, and hands a copy
of the tick's results to a publisher thread, which encodes and puts the state
at the state rate. Queries are answered from immutable snapshots the loop
swaps in (configuration) or that never change (robot description), so no
callback touches the loop's objects and the loop never waits on the network.

Safety: a velocity command expires after ``deadman_s`` (the robot stops and
stands); an e-stop freezes motion until a reset; one operator holds the
control lease at a time and loses it after ``lease_timeout_s`` of silence.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from backend import protocol
from backend.control.controller import Command, Controller, Telemetry, validate_command
from backend.control.gaits import DEFAULT_PARAMS, PHASE_TABLES, Gait, GaitParams
from backend.frames import SensorFrame
from backend.link import LinkOptions, open_session
from backend.params import bounds_of
from backend.protocol import Keys, ProtocolError
from backend.sim import SimRobot
from robot_model.geometry import REFERENCE, RobotGeometry
from robot_model.rotations import Array

RTF_WINDOW_S = 1.0
MAX_LAG_S = 0.1  # further behind wall-clock than this, the loop gives up catching up (and counts it)


@dataclass(frozen=True, kw_only=True)
class ServiceConfig:
    """Rates, timeouts and limits of the backend service."""

    robot_id: str = "hexapod"
    state_rate_hz: float = 50.0
    speed: float | None = 1.0  # simulated seconds per wall second; None: as fast as possible
    deadman_s: float = 0.5
    lease_timeout_s: float = 3.0
    inbox_size: int = 1024
    commands_per_tick: int = 64

    def __post_init__(self) -> None:
        protocol.check_robot_id(self.robot_id)
        checks = {
            "state_rate_hz": (self.state_rate_hz, 0.1, 500.0),
            "deadman_s": (self.deadman_s, 0.05, 60.0),
            "lease_timeout_s": (self.lease_timeout_s, 0.1, 3600.0),
        }
        if self.speed is not None:
            checks["speed"] = (self.speed, 0.01, 100.0)
        for name, (value, low, high) in checks.items():
            if not (isinstance(value, int | float) and math.isfinite(value) and low <= value <= high):
                raise ValueError(f"{name} must be in [{low}, {high}], got {value!r}")


@dataclass(frozen=True)
class _Outgoing:
    """What the loop hands the publisher for one tick (copies: the publisher never sees live objects)."""

    telemetry: Telemetry
    frame: SensorFrame
    links: Array
    planned_feet_w_m: Array  # (6, 3) in the controller's odometry frame
    cog_w_m: Array  # (3,) whole-robot centre of mass
    status: dict[str, Any]


@dataclass
class _Lease:
    holder: str | None = None
    heard_s: float = 0.0  # monotonic time of the holder's last accepted command


class Backend:
    """Sim + controller + Zenoh. ``with Backend(...) as b: b.run(stop_event)``."""

    def __init__(self, config: ServiceConfig, link: LinkOptions, geom: RobotGeometry = REFERENCE) -> None:
        self.config = config
        self.keys = Keys(config.robot_id)
        self.geom = geom
        self.sim = SimRobot(geom)
        self.controller = Controller(geom, control_dt_s=self.sim.config.control_dt_s)
        self.frame = self.sim.read()
        self.controller.reset(self.frame)
        self._command = Command()
        self._velocity_heard_s: float | None = None  # monotonic time of the last velocity command
        self._velocity_stamp_s: float | None = None
        self._lease = _Lease()
        self._inbox: collections.deque[tuple[str, bytes, float]] = collections.deque(maxlen=config.inbox_size)
        self._tick_times = collections.deque(maxlen=round(RTF_WINDOW_S / self.controller.control_dt_s))
        self.deadline_misses = 0
        self.ticks = 0
        self._description = protocol.encode(self._describe())
        self._config_bytes = protocol.encode(self._config_message())
        self._map_bytes = protocol.encode(flat_map_message())
        self._session = open_session(link)
        try:
            self._publisher = _Publisher(self._session, self.keys, config.state_rate_hz)
            self._subscriber = self._session.declare_subscriber(self.keys.commands, self._on_command)
            self._queryables = [
                self._session.declare_queryable(self.keys.config, lambda q: q.reply(q.key_expr, self._config_bytes)),
                self._session.declare_queryable(
                    self.keys.description, lambda q: q.reply(q.key_expr, self._description)
                ),
                self._session.declare_queryable(self.keys.map, lambda q: q.reply(q.key_expr, self._map_bytes)),
                self._session.declare_queryable(self.keys.terrain, _refuse_terrain_upload),
            ]
            self._token = self._session.liveliness().declare_token(self.keys.alive)
        except BaseException:
            self._session.close()
            raise

    # ---------------------------------------------------------------- lifecycle

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop publishing, withdraw the liveliness token and close the session (idempotent)."""
        if self._session is None:
            return
        self._publisher.close()
        self._token.undeclare()
        self._session.close()
        self._session = None  # type: ignore[assignment]

    def _on_command(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: enqueue only."""
        self._inbox.append((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

    # ---------------------------------------------------------------- the loop

    def run(self, stop: threading.Event, duration_s: float | None = None) -> None:
        """Tick until ``stop`` is set (or ``duration_s`` of simulated time has passed)."""
        dt = self.controller.control_dt_s
        speed = self.config.speed
        t_end = None if duration_s is None else self.frame.time_s + duration_s
        anchor_wall, anchor_sim = time.monotonic(), self.frame.time_s
        while not stop.is_set() and (t_end is None or self.frame.time_s < t_end - 1e-9):
            self.tick()
            if speed is None:
                continue
            due = anchor_wall + (self.frame.time_s - anchor_sim) / speed
            lag = time.monotonic() - due
            if lag < 0.0:
                time.sleep(-lag)
            elif lag > dt / speed:
                self.deadline_misses += 1
                if lag > MAX_LAG_S:  # overloaded: stop trying to catch up, run late from now on
                    anchor_wall, anchor_sim = time.monotonic(), self.frame.time_s

    def tick(self) -> None:
        """One control tick: apply queued commands, safety timers, controller, simulation, publish."""
        now = time.monotonic()
        events = self._drain_inbox(now)
        events += self._check_timers(now)
        actuators, telemetry = self.controller.step(self.frame, self._command)
        self.frame = self.sim.step(actuators)
        self.ticks += 1
        self._tick_times.append(now)
        events += [_event(telemetry.time_s, e.kind, e.message) for e in telemetry.events]
        self._publisher.submit(
            events,
            _Outgoing(
                telemetry,
                self.frame,
                self.sim.link_poses(),
                self.controller.plan.feet_w_m,
                self.sim.cog_w(),
                self._status(),
            ),
        )

    def _status(self) -> dict[str, Any]:
        lease = self._lease
        return {
            "rtf": None if self.real_time_factor is None else round(self.real_time_factor, 3),
            "deadline_misses": self.deadline_misses,
            "lease_holder": lease.holder,
            "velocity_stamp_s": self._velocity_stamp_s,
            "velocity_request": {
                "vx_mps": self._command.vx_mps,
                "vy_mps": self._command.vy_mps,
                "yaw_rate_rad_s": self._command.yaw_rate_rad_s,
            },
        }

    @property
    def real_time_factor(self) -> float | None:
        """Simulated seconds per wall second over the last second of ticks."""
        times = self._tick_times
        if len(times) < 2 or times[-1] <= times[0]:
            return None
        return (len(times) - 1) * self.controller.control_dt_s / (times[-1] - times[0])

    def _check_timers(self, now: float) -> list[dict]:
        events = []
        if self._velocity_heard_s is not None and now - self._velocity_heard_s > self.config.deadman_s:
            self._velocity_heard_s = None
            if (self._command.vx_mps, self._command.vy_mps, self._command.yaw_rate_rad_s) != (0.0, 0.0, 0.0):
                self._command = dataclasses.replace(self._command, vx_mps=0.0, vy_mps=0.0, yaw_rate_rad_s=0.0)
                message = f"no velocity command for {self.config.deadman_s:g} s: stopping"
                self.controller.halt(message)
                events.append(self._loop_event("deadman", message))
        lease = self._lease
        if lease.holder is not None and now - lease.heard_s > self.config.lease_timeout_s:
            events.append(self._loop_event("lease", f"control lease of {lease.holder!r} lapsed (silent)"))
            lease.holder = None
        return events

    def _loop_event(self, kind: str, message: str, **extra: Any) -> dict:
        return _event(self.frame.time_s, kind, message, **extra)

    # ---------------------------------------------------------------- commands

    def _drain_inbox(self, now: float) -> list[dict]:
        events: list[dict] = []
        for _ in range(min(len(self._inbox), self.config.commands_per_tick)):
            key, payload, received_s = self._inbox.popleft()
            name = "?"
            command = None
            try:
                name = self.keys.command_name(key)
                command = protocol.parse_command(name, payload)
                message = self._apply(command, received_s)
            except ProtocolError as err:
                operator = command.operator if command is not None else None  # docs: when it could be read
                events.append(self._loop_event("refused", f"{name}: {err}", command=name, operator=operator))
                continue
            if message is not None:
                events.append(self._loop_event(name, message, operator=command.operator, command=name))
        return events

    def _apply(self, command: protocol.Cmd, received_s: float) -> str | None:
        """Apply one parsed command; returns an event message, or raises ProtocolError with the refusal."""
        if isinstance(command, protocol.EstopCmd):  # anyone with command rights may stop the robot
            self.controller.estop()
            self._command = dataclasses.replace(self._command, vx_mps=0.0, vy_mps=0.0, yaw_rate_rad_s=0.0)
            return f"e-stop by {command.operator}: motion frozen until reset"
        self._check_lease(command, received_s)
        if isinstance(command, protocol.LeaseCmd):
            return self._lease_message(command)
        if self.controller.estopped and not isinstance(command, protocol.ResetCmd):
            raise ProtocolError("e-stop is engaged: send reset first")
        if isinstance(command, protocol.VelocityCmd):
            return self._apply_velocity(command, received_s)
        if isinstance(command, protocol.GaitCmd):
            self._set(dataclasses.replace(self._command, gait=command.gait, params=DEFAULT_PARAMS[command.gait]))
            return f"gait {command.gait.value} requested by {command.operator}"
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
        raise ProtocolError("terrain loading is not available yet: this backend simulates flat ground only")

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
        self._set(
            dataclasses.replace(
                self._command, vx_mps=command.vx_mps, vy_mps=command.vy_mps, yaw_rate_rad_s=command.yaw_rate_rad_s
            )
        )
        self._velocity_heard_s, self._velocity_stamp_s = received_s, command.stamp_s
        return None  # velocity commands stream at 10+ Hz: no event each

    def _reset(self, command: protocol.ResetCmd) -> str:
        c, s = math.cos(command.yaw_rad), math.sin(command.yaw_rad)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        position = np.array([command.x_m, command.y_m, self.geom.body.standing_height_m])
        try:
            self.frame = self.sim.reset(position, rotation, time_s=self.frame.time_s)
        except ValueError as err:
            raise ProtocolError(f"reset refused: {err}") from None
        self.controller.reset(self.frame)
        self._command = Command()
        self._velocity_heard_s = self._velocity_stamp_s = None
        return f"reset by {command.operator}: standing at ({command.x_m:g}, {command.y_m:g}) m"

    def _check_lease(self, command: protocol.Cmd, received_s: float) -> None:
        """One operator commands at a time; the first to command (or acquire) takes the lease."""
        lease = self._lease
        if lease.holder is not None and lease.holder != command.operator:
            raise ProtocolError(f"control is held by {lease.holder!r}; you ({command.operator!r}) can watch")
        if isinstance(command, protocol.LeaseCmd) and command.action == "release":
            return
        lease.holder, lease.heard_s = command.operator, max(lease.heard_s, received_s)

    def _lease_message(self, command: protocol.LeaseCmd) -> str | None:
        if command.action == "release":
            if self._lease.holder == command.operator:
                self._lease.holder = None
                return f"{command.operator} released control"
            return None
        return f"{command.operator} holds control" if command.action == "acquire" else None

    # ---------------------------------------------------------------- queries

    def _describe(self) -> dict:
        body = self.geom.body
        return {
            "v": protocol.PROTOCOL_VERSION,
            "robot_id": self.config.robot_id,
            "links": self.sim.robot_description(),
            "legs": [{"leg": i + 1, "foot_link": f"leg{i + 1}_foot"} for i in range(6)],
            "foot_radius_m": self.geom.leg.foot_radius_m,
            "standing_height_m": body.standing_height_m,
            "body_half_size_m": list(body.shell_half_size_m),
            "stroke_m": self.geom.leg.stroke_m,
            "mass_kg": self.sim.total_mass_kg,
        }

    def _config_message(self) -> dict:
        cfg = self.config
        return {
            "v": protocol.PROTOCOL_VERSION,
            "robot_id": cfg.robot_id,
            "gaits": {
                g.value: {
                    "label": PHASE_TABLES[g].label,
                    "duty_factor": PHASE_TABLES[g].duty_factor,
                    "defaults": dataclasses.asdict(DEFAULT_PARAMS[g]),
                }
                for g in Gait
            },
            "gait_param_bounds": {k: dataclasses.asdict(b) for k, b in bounds_of(GaitParams).items()},
            "state_rate_hz": cfg.state_rate_hz,
            "deadman_s": cfg.deadman_s,
            "lease_timeout_s": cfg.lease_timeout_s,
            "speed": cfg.speed,
            "control_dt_s": self.controller.control_dt_s,
            "margin_threshold": self.controller.adapter.config.margin_threshold,
            "limits": {"max_speed_mps": 1.0, "max_yaw_rate_rad_s": 2.0, "max_push_n": 5000.0},
            "commands": list(protocol.COMMAND_NAMES),
        }


def _refuse_terrain_upload(query: zenoh.Query) -> None:
    query.reply_err(
        protocol.encode(
            {
                "v": 1,
                "accepted": False,
                "reason": "terrain upload is not available yet: this backend simulates flat ground only",
            }
        )
    )


def flat_map_message() -> dict:
    """The elevation map of the flat floor (until terrain loading lands)."""
    return {"v": protocol.PROTOCOL_VERSION, "kind": "flat", "ground_z_m": 0.0, "resolution_m": None, "heights": None}


def _event(t_s: float, kind: str, message: str, **extra: Any) -> dict:
    return {
        "v": protocol.PROTOCOL_VERSION,
        "t_s": round(t_s, 4),
        "wall_s": time.time(),
        "kind": kind,
        "message": message,
        **{k: v for k, v in extra.items() if v is not None},
    }


class _Publisher:
    """Publisher thread: encodes the newest tick's state at the state rate, and every event at once."""

    def __init__(self, session: zenoh.Session, keys: Keys, rate_hz: float) -> None:
        self._period_s = 1.0 / rate_hz
        self._state = session.declare_publisher(keys.state, congestion_control=zenoh.CongestionControl.DROP)
        self._events = session.declare_publisher(keys.events, congestion_control=zenoh.CongestionControl.BLOCK)
        self._robot_id = keys.robot_id
        self._latest: _Outgoing | None = None
        self._pending_events: list[dict] = []
        self._wake = threading.Condition()
        self._closed = False
        self.published = 0
        self._seq = 0
        self._thread = threading.Thread(target=self._run, name="state-publisher", daemon=True)
        self._thread.start()

    def submit(self, events: list[dict], outgoing: _Outgoing) -> None:
        with self._wake:
            self._latest = outgoing
            if events:
                self._pending_events.extend(events)
                self._wake.notify()

    def close(self) -> None:
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._thread.join(timeout=2.0)
        self._state.undeclare()
        self._events.undeclare()

    def _run(self) -> None:
        next_due = time.monotonic()
        while True:
            with self._wake:
                self._wake.wait(timeout=max(0.0, next_due - time.monotonic()))
                if self._closed:
                    return
                events, self._pending_events = self._pending_events, []
                latest = self._latest if time.monotonic() >= next_due else None
                if latest is not None:
                    self._latest = None
            for event in events:
                self._events.put(protocol.encode(event))
            if latest is not None:
                self._seq += 1
                self._state.put(protocol.encode(state_message(self._robot_id, self._seq, latest)))
                self.published += 1
                next_due = max(next_due + self._period_s, time.monotonic() - self._period_s)


def _r(values: Array | None, digits: int = 4) -> list | None:
    return None if values is None else np.round(np.asarray(values, dtype=float), digits).tolist()


def state_message(robot_id: str, seq: int, out: _Outgoing) -> dict:
    """The ``state`` message (docs/protocol.md lists every field)."""
    tel, frame, est = out.telemetry, out.frame, out.telemetry.stability
    forces = frame.foot_force_w_n
    return {
        "v": protocol.PROTOCOL_VERSION,
        "robot_id": robot_id,
        "seq": seq,
        "t_s": round(frame.time_s, 4),
        "wall_s": time.time(),
        "body": {
            "pos_m": _r(frame.body_pos_w_m),
            "quat_wxyz": _r(frame.body_quat_wxyz, 5),
            "rpy_rad": _r(tel.body_rpy_rad, 5),
            "vel_mps": _r(frame.body_vel_w_mps),
            "angvel_rad_s": _r(frame.body_angvel_w_rad_s),
        },
        "actuators": {
            "length_m": _r(frame.actuator_pos_m, 5),
            "setpoint_m": _r(tel.q_ref_m, 5),
            "saturated": tel.servo_saturated,
        },
        "legs": [
            {
                "leg": i + 1,
                "phase": tel.leg_phase[i].value,
                "contact": bool(tel.contact[i]),
                "force_n": _r(forces[i], 1),
                "force_filtered_z_n": round(float(est.force_filtered_n[i]), 1),
                "foot_planned_m": _r(out.planned_feet_w_m[i]),
            }
            for i in range(6)
        ],
        "stability": {
            "margin": round(est.margin, 4),
            "margin_predicted": round(est.margin_predicted, 4),
            "zmp_m": _r(est.zmp_w_m),
            "zmp_predicted_m": _r(est.zmp_predicted_w_m),
            "zmp_multibody_m": _r(tel.zmp_multibody_w_m),
            "support_polygon_m": _r(est.support_polygon_w_m),
            "total_force_n": round(est.total_force_n, 1),
            "cog_m": _r(out.cog_w_m),
        },
        "gait": tel.gait.value,
        "operator_gait": tel.operator_gait.value,
        "adapting": tel.adapting,
        "estop": tel.estopped,
        "command": {
            "vx_mps": tel.command.vx_mps,
            "vy_mps": tel.command.vy_mps,
            "yaw_rate_rad_s": tel.command.yaw_rate_rad_s,
        },
        "speed_mps": round(float(np.hypot(*frame.body_vel_w_mps[:2])), 4),
        "step_index": tel.step_index,
        "links": _r(out.links, 4),
        **out.status,
    }


def run_backend(
    config: ServiceConfig,
    link: LinkOptions,
    stop: threading.Event,
    duration_s: float | None = None,
    ready: Path | None = None,
) -> Backend:
    """Open, run until stopped, close. ``ready``: a file written once the session is up (for scripts)."""
    with Backend(config, link) as backend:
        if ready is not None:
            ready.write_text("ready\n")
        backend.run(stop, duration_s)
    return backend
