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
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from backend.control.command import limits as command_limits
from backend.control.compliance import ComplianceConfig
from backend.control.controller import Command, Controller
from backend.control.gaits import DEFAULT_PARAMS, PHASE_TABLES, Gait, GaitParams
from backend.control.plan_ahead import PlanAheadConfig
from backend.control.plan_process import PlannerProcess
from backend.control.plan_worker import WORKER_START_S, ProcessRunner
from backend.control.posture import PostureConfig
from backend.loading.worker import (
    GroundLoader,
    TerrainWorker,
    map_message,
)
from backend.params import bounds_of
from backend.recording.channels import Topic
from backend.recording.tap import NO_RECORDING, Tap
from backend.service.commands import CommandHandling
from backend.service.config import ServiceConfig
from backend.service.intake import Intake, Received, pull_estops, pull_samples
from backend.service.lease import ControlLease
from backend.service.pacing import Pacer
from backend.service.publishing import Outgoing, StatePublisher, event_message
from backend.service.recording_toggle import RecordToggle, SwitchTap
from backend.service.terrain_swaps import TerrainSwaps
from backend.service.upload_parts import UploadParts
from backend.wire import protocol
from backend.wire.link import LinkOptions, declare_access_queryable, open_session, read_users
from backend.wire.protocol import Keys, ProtocolError
from backend.world.ground import GroundGrid
from backend.world.lidar_sweep import LidarSweeper
from backend.world.sim import SimRobot
from robot_model.geometry import REFERENCE, RobotGeometry

V = protocol.PROTOCOL_VERSION  # of every reply the backend makes
# Puts per second per command key that zenoh passes from one remote session (the rest it drops in Rust, unseen
# and uncounted): a flood of 50-400 k/s reaches Python at this rate, where the intake's per-sender limit counts it.
INGRESS_RATE_HZ = 2000.0
RING_SIZE = 16384  # commands zenoh holds for the loop (newest kept): 8 ticks of the fastest flood
ESTOP_SUFFIX = "/estop"  # the last chunk of an e-stop's key, whoever sends it
INLINE_ANSWER_S = 0.01  # at most one answering state per this period is put by the loop itself (<= 2 % of it)
INTERRUPT_LEAD_S = 0.02  # the planner process has this long to re-plan a touch-down before it is due
UPLOAD_SLACK_BYTES = 64 * 1024  # zenoh's message limit: the upload limit plus the query's own framing


class Backend(TerrainSwaps, CommandHandling):
    """Sim + controller + Zenoh. ``with Backend(...) as b: b.run(stop_event)``."""

    def __init__(
        self,
        config: ServiceConfig,
        link: LinkOptions,
        geom: RobotGeometry = REFERENCE,
        *,
        ground_loader: GroundLoader | None = None,
        recording: Tap = NO_RECORDING,
        planner_process: PlannerProcess | None = None,
    ) -> None:
        self.config = config
        # what goes out, commands and their outcomes (backend.recording): --record's recording, or the Record
        # toggle's (backend.service.recording_toggle)
        self._recording = SwitchTap(recording)
        cli_file = None if recording is NO_RECORDING else getattr(recording, "path", None)
        self._record = RecordToggle(self._recording, config.record_folder, config.robot_id, self._record_outcome,
                                    cli_file=cli_file)  # fmt: skip
        self.keys = Keys(config.robot_id)
        self.geom = geom
        self.sim = SimRobot(geom)
        self.terrain_name: str | None = None
        self._terrain = TerrainWorker(
            geom, self.sim.config, ground_loader, self._terrain_stage, max_upload_bytes=config.max_upload_bytes
        )
        self._async_events: collections.deque[dict] = collections.deque()  # from other threads, drained per tick
        self._lidar = LidarSweeper()
        self._mapped_bytes: bytes | None = None  # the robot's own map from its LIDAR sweeps
        planner = ProcessRunner(started=planner_process)  # waited for before the backend goes online
        self.controller = Controller(
            geom,
            control_dt_s=self.sim.config.control_dt_s,
            compliance_config=ComplianceConfig(enabled=config.compliance),
            posture_config=PostureConfig(),
            planner_runner=planner,  # steps planned ahead in a worker process, off the tick
            # a touch-down re-plan (a halt, a late foot) is asked for 20 ms ahead, so its plan is ready by then
            plan_ahead_config=PlanAheadConfig(interrupt_lead_s=INTERRUPT_LEAD_S),
        )
        self.frame = self.sim.read()
        self.controller.reset(self.frame)
        self._command = Command()
        self._velocity_heard_s: float | None = None  # monotonic time of the last velocity command
        self._velocity_stamp_s: float | None = None
        self._acknowledge = False  # a command took effect this tick: its state goes out at once
        self._inline_answer_s = float("-inf")  # when an answering state last went out from the loop's thread
        self._lease = ControlLease(config.lease_timeout_s)
        self._upload_parts = UploadParts(config.max_upload_bytes, config.upload_part_bytes)
        self._intake = Intake(dataclasses.replace(config.intake, inbox_size=config.inbox_size))
        self._pacer = Pacer(self.controller.control_dt_s, config.speed)
        self.ticks = 0
        self._description = protocol.encode(self._describe())
        self._config_bytes = protocol.encode(self._config_message())
        self._map_bytes = protocol.encode(map_message(None, None))
        for topic, data in ((Topic.CONFIG, self._config_bytes), (Topic.DESCRIPTION, self._description),
                            (Topic.MAP, self._map_bytes)):  # fmt: skip
            self._recording.put(topic, data)
        limits = tuple((self.keys.cmd_any(name), INGRESS_RATE_HZ) for name in protocol.COMMAND_NAMES if name != "estop")
        max_bytes = config.max_upload_bytes + UPLOAD_SLACK_BYTES
        options = dataclasses.replace(
            link, max_message_bytes=max_bytes, stamp_arrivals=True, ingress_rate_limits=limits
        )
        try:
            self._session = open_session(options)
        except BaseException:
            self.controller.close()  # its planner process
            raise
        try:
            self._publisher = StatePublisher(self._session, self.keys, config.state_rate_hz, recording=self._recording)
            ring = zenoh.handlers.RingChannel(RING_SIZE)  # pulled by the loop: no GIL per sample
            self._subscriber = self._session.declare_subscriber(self.keys.commands, ring)
            # e-stops: a ring of their own, emptied first in every tick (no callback thread has to win the GIL)
            self._estop_ring = self._session.declare_subscriber(self.keys.estops, zenoh.handlers.RingChannel(RING_SIZE))
            self._queryables = [
                self._session.declare_queryable(self.keys.config, lambda q: q.reply(q.key_expr, self._config_bytes)),
                self._session.declare_queryable(
                    self.keys.description, lambda q: q.reply(q.key_expr, self._description)
                ),
                self._session.declare_queryable(self.keys.map, self._on_map_query),
                self._session.declare_queryable(self.keys.terrain_uploads, self._on_terrain_upload),
            ]
            if link.users_file is not None:  # this session checks passwords: it tells each user its role
                users = {name: role for name, (_, role) in read_users(link.users_file).items()}
                self._queryables.append(declare_access_queryable(self._session, self.keys.access, users))
            if not planner.wait_ready():  # online means commands take effect: not while the planner imports
                raise RuntimeError(f"the planner process did not start within {WORKER_START_S:g} s")
            self._token = self._session.liveliness().declare_token(self.keys.alive)
        except BaseException:
            self._session.close()
            self.controller.close()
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
        self._record.close()  # a toggled recording's file finished
        self._publisher.close()
        self._terrain.close()
        self._token.undeclare()
        self._session.close()
        self._session = None  # type: ignore[assignment]
        self.controller.close()

    # ---------------------------------------------------------------- the loop

    def run(self, stop: threading.Event, duration_s: float | None = None) -> None:
        """Tick until ``stop`` is set (or ``duration_s`` of simulated time has passed), paced to wall time by
        the pacer (``backend.service.pacing``): time lost to a stall is dropped and reported, never caught up."""
        t_end = None if duration_s is None else self.frame.time_s + duration_s
        self._pacer.start(self.frame.time_s)
        while not stop.is_set() and (t_end is None or self.frame.time_s < t_end - 1e-9):
            self.tick()
            for event in self._pacer.after_tick(self.frame.time_s):
                self._async_events.append(self._loop_event(event.kind, event.message))

    @property
    def deadline_misses(self) -> int:
        """Ticks that ended more than one tick period late, since start."""
        return self._pacer.deadline_misses

    def tick(self) -> None:
        """One control tick: apply queued commands, safety timers, controller, simulation, publish."""
        now = time.monotonic()
        self._intake.tick(now)
        pull_estops(self._estop_ring, self._intake, now, time.time())
        events = self._apply_estops(now)  # before anything else
        estopped = bool(events)
        pull_samples(self._subscriber, self._intake, now, time.time(), ESTOP_SUFFIX)
        self._apply_terrain_results()
        events += self._drain_inbox(now)
        while self._async_events:
            events.append(self._async_events.popleft())
        events += self._check_timers(now)
        actuators, telemetry = self.controller.step(self.frame, self._command)
        self.frame = self.sim.step(actuators)
        events += self._scan()
        self.ticks += 1
        events += [event_message(telemetry.time_s, e.kind, e.message) for e in telemetry.events]
        answer = self._take_acknowledge()
        inline = estopped or (answer and self._answer_inline(now))
        self._publisher.submit(
            events,
            Outgoing(
                telemetry,
                self.frame,
                self.sim.link_poses(),
                self.controller.plan.feet_w_m,
                self.sim.cog_w(),
                self._status(),
            ),
            urgent=answer,  # the state that shows a command goes out at once
            inline=inline,  # from this thread: one that shows an e-stop, and most answers (see _answer_inline)
        )

    def _scan(self) -> list[dict]:
        """LIDAR scans of a sweep in progress: points to the publisher, the fused map at the end."""
        points, done = self._lidar.update(self.sim, self.frame)
        if points is None:
            return []
        self._publisher.submit_lidar(self.frame.time_s, points, self._lidar.progress)
        if not done:
            return []
        observed_map = self._lidar.observed_map
        assert observed_map is not None
        self._mapped_bytes = protocol.encode(map_message(GroundGrid(observed_map), "lidar"))
        self._recording.put(Topic.MAP_LIDAR, self._mapped_bytes)
        observed = int(self._lidar.mapped.observed.sum())
        message = f"LIDAR sweep done: {self._lidar.swept_points} points, {observed} map cells observed"
        return [self._loop_event("lidar", message)]

    def _status(self) -> dict[str, Any]:
        lease = self._lease
        return {
            "rtf": None if self.real_time_factor is None else round(self.real_time_factor, 3),
            "deadline_misses": self.deadline_misses,
            "late_ticks": round(self._pacer.late_fraction, 4),  # share of the last second's ticks
            "slow": self._pacer.slow,
            "dropped_s": round(self._pacer.dropped_s, 3),
            "lease_holder": lease.holder,
            "intake": dict(self._intake.counts),  # commands dropped (inbox full, over the rate) and refused as stale
            "lidar": {"sweeping": self._lidar.active, "progress": round(self._lidar.progress, 3)},
            "recording": self._record.status(),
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
        return self._pacer.real_time_factor

    def _check_timers(self, now: float) -> list[dict]:
        events = []
        if self._velocity_heard_s is not None and now - self._velocity_heard_s > self.config.deadman_s:
            self._velocity_heard_s = None
            if (self._command.vx_mps, self._command.vy_mps, self._command.yaw_rate_rad_s) != (0.0, 0.0, 0.0):
                self._command = dataclasses.replace(self._command, vx_mps=0.0, vy_mps=0.0, yaw_rate_rad_s=0.0)
                message = f"no velocity command for {self.config.deadman_s:g} s: stopping"
                self.controller.halt(message)
                events.append(self._loop_event("deadman", message))
        stopped = self._record.check(now)  # a toggled recording over its size, or failed
        if stopped is not None:
            events.append(self._loop_event("record", stopped, command="record"))
        lost = self._lease.lapse(now)
        if lost is not None:
            events.append(self._loop_event("lease", f"control lease of {lost!r} lapsed (silent)"))
        return events

    def _record_outcome(self, kind: str, message: str, operator: str, ok: bool) -> None:
        """A Record toggle's helper thread: a recording started or stopped (``message``), or was refused (the
        reason: to the operator on its reply key, and as a ``refused`` event like any refusal)."""
        text = message if ok else f"record: {message}"
        self._async_events.append(self._loop_event(kind, text, operator=operator, command="record"))
        if not ok:
            self._reply_privately(operator, {"v": V, "accepted": False, "command": "record", "reason": message})

    def _loop_event(self, kind: str, message: str, **extra: Any) -> dict:
        return event_message(self.frame.time_s, kind, message, **extra)

    # ---------------------------------------------------------------- commands

    def _apply_estops(self, now: float) -> list[dict]:
        """Every e-stop waiting: applied at once, one event per operator per tick."""
        events: list[dict] = []
        stopped_by: set[str] = set()
        for item in self._intake.take_estops():
            try:
                command = protocol.parse_command("estop", item.payload)
            except ProtocolError as err:
                self._recording.command(item.key, item.payload, False, str(err), self.frame.time_s)
                events += self._refusal(item, "estop", str(err), now)
                continue
            message = self._apply(command, item.received_s)
            self._recording.command(item.key, item.payload, True, None, self.frame.time_s)
            if command.operator not in stopped_by and message is not None:
                stopped_by.add(command.operator)
                events.append(self._loop_event("estop", message, operator=command.operator, command="estop"))
        return events

    def _drain_inbox(self, now: float) -> list[dict]:
        events: list[dict] = []
        wall_s = time.time()
        for item in self._intake.take(self.config.commands_per_tick):
            name, operator = "?", None
            try:
                name, operator = self.keys.command_source(item.key)  # the sender is the key's, never the payload's
                command = msgspec.structs.replace(protocol.parse_command(name, item.payload), operator=operator)
                stale = self._intake.stale_reason(item, getattr(command, "stamp_s", None), now, wall_s)
                if stale is not None:
                    raise ProtocolError(stale)
                message = self._apply(command, item.received_s)
                self._acknowledge = True
            except ProtocolError as err:
                self._recording.command(item.key, item.payload, False, str(err), self.frame.time_s)
                events += self._refusal(item, name, str(err), now, operator)
                continue
            self._recording.command(item.key, item.payload, True, None, self.frame.time_s)
            if message is not None:
                events.append(self._loop_event(name, message, operator=command.operator, command=name))
        for sender, count, summary in self._intake.refusal_summaries(now):
            events.append(self._loop_event("refused", summary, operator=sender, command="summary", count=count))
        report = self._intake.drop_report(now)
        if report is not None:
            events.append(self._loop_event("dropped", report, counts=dict(self._intake.counts)))
        return events

    def _answer_inline(self, now: float) -> bool:
        """Whether the state that answers a command is encoded and put by this thread, now (~0.1-0.2 ms of the
        tick) rather than by the publisher thread, which must first be scheduled and win the GIL (up to the
        5 ms switch interval: the tail of command to effect): at most once per INLINE_ANSWER_S, so that a
        stream of commands costs the loop a bounded share of its time."""
        if now - self._inline_answer_s < INLINE_ANSWER_S:
            return False
        self._inline_answer_s = now
        return True

    def _take_acknowledge(self) -> bool:
        """Whether a command took effect since the last call (its state goes out at once, as an answer)."""
        applied, self._acknowledge = self._acknowledge, False
        return applied

    def _refusal(self, item: Received, name: str, reason: str, now: float, operator: str | None = None) -> list[dict]:
        """A refusal, unless its sender has had its share of them this second (then counted): the reason to the
        sender alone (``reply/<sender>``) and a ``refused`` event, which for a terrain command is only a short
        line (a path's refusal says what the sender asked for, which is theirs to know)."""
        if not self._intake.admit_refusal(item.sender, name, reason, now):
            return []
        self._reply_privately(operator or item.sender, {"v": V, "accepted": False, "command": name, "reason": reason})
        text = f"{name}: {reason}" if name != "terrain" else f"terrain: refused; the reason went to {operator} alone"
        return [self._loop_event("refused", text, command=name, operator=operator)]

    def _reply_privately(self, identity: str, body: dict) -> None:
        """Put ``body`` on ``identity``'s own reply key (by the publisher thread); not if no key can name it."""
        try:
            key = self.keys.reply_to(identity)
        except ValueError:
            return
        self._publisher.reply(key, body)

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
            }
            | {protocol.AUTO_GAIT: {"label": "rolling choice", "duty_factor": None, "defaults": None}},
            "gait_param_bounds": {k: dataclasses.asdict(b) for k, b in bounds_of(GaitParams).items()},
            "state_rate_hz": cfg.state_rate_hz,
            "deadman_s": cfg.deadman_s,
            "lease_timeout_s": cfg.lease_timeout_s,
            "speed": cfg.speed,
            "control_dt_s": self.controller.control_dt_s,
            "margin_threshold": self.controller.adapter.config.margin_threshold,
            "limits": command_limits(),  # backend.control.command defines each once
            "commands": list(protocol.COMMAND_NAMES),
            "terrain_upload": self._terrain.available,  # the terrain query and command can load files
            "max_upload_bytes": cfg.max_upload_bytes,  # larger uploads are dropped by zenoh as they arrive
            "upload_part_bytes": cfg.upload_part_bytes,  # larger uploads come in parts
            "lidar_scan": True,  # cmd/lidar sweeps
            "record_toggle": cfg.record_folder is not None,  # cmd/record starts and stops recordings
            "compliance": cfg.compliance,  # the swings feel for the ground and plan on a loaded terrain's map
        }


def run_backend(
    config: ServiceConfig,
    link: LinkOptions,
    stop: threading.Event,
    duration_s: float | None = None,
    *,
    terrain: Path | None = None,
    ground_loader: GroundLoader | None = None,
    recording: Tap = NO_RECORDING,
    planner_process: PlannerProcess | None = None,
) -> Backend:
    """Open (on ``terrain`` if given), run until stopped, close. ``recording``: where what crosses the protocol
    is handed too (a :class:`backend.recording.writer.Recorder`; its owner closes it). ``planner_process``:
    the planner's worker, started early (backend.control.plan_process), else one is started now."""
    backend = Backend(config, link, ground_loader=ground_loader, recording=recording, planner_process=planner_process)
    with backend:
        if terrain is not None:
            backend.load_terrain_now(terrain)
            print(f"terrain {terrain.name} loaded", flush=True)
        backend.run(stop, duration_s)
    return backend
