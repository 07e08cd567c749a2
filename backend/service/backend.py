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
import urllib.parse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from backend.control.command import limits as command_limits
from backend.control.compliance import ComplianceConfig
from backend.control.controller import Command, Controller, validate_command
from backend.control.gaits import DEFAULT_PARAMS, PHASE_TABLES, Gait, GaitParams
from backend.control.plan_worker import ProcessRunner
from backend.control.posture import PostureConfig
from backend.loading.files import BUNDLED_TERRAINS, TerrainFileError, resolve_terrain_path
from backend.loading.index import documented_start
from backend.loading.worker import (
    MAX_UPLOAD_BYTES,
    GroundLoader,
    TerrainJob,
    TerrainResult,
    TerrainWorker,
    map_message,
)
from backend.params import bounds_of
from backend.service.intake import Intake, IntakeConfig, Received, pull_estops, pull_samples
from backend.service.lease import ControlLease, LeaseHeldError
from backend.service.pacing import Pacer
from backend.service.publishing import Outgoing, StatePublisher, event_message
from backend.wire import protocol
from backend.wire.link import LinkOptions, declare_access_queryable, open_session, read_users
from backend.wire.protocol import Keys, ProtocolError
from backend.world.ground import GroundGrid
from backend.world.lidar_sweep import LidarSweeper
from backend.world.sim import SimRobot
from robot_model.geometry import REFERENCE, RobotGeometry

V = protocol.PROTOCOL_VERSION  # of every reply the backend makes
STAGE_TEXT = {  # a terrain load's stages, as its progress events say them
    "parse": "reading the file",
    "clean": "cleaning the cloud",
    "map": "mapping the region of interest",
    "poses": "looking for places to stand",
    "world": "building the simulated world",
}
# Puts per second per command key that zenoh passes from one remote session (the rest it drops in Rust, unseen
# and uncounted): a flood of 50-400 k/s reaches Python at this rate, where the intake's per-sender limit counts it.
INGRESS_RATE_HZ = 2000.0
RING_SIZE = 16384  # commands zenoh holds for the loop (newest kept): 8 ticks of the fastest flood
ESTOP_SUFFIX = "/estop"  # the last chunk of an e-stop's key, whoever sends it
UPLOAD_SLACK_BYTES = 64 * 1024  # zenoh's message limit: the upload limit plus the query's own framing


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
    # per-sender rates, staleness and refusal summaries (its inbox_size is replaced by ours)
    intake: IntakeConfig = dataclasses.field(default_factory=IntakeConfig)
    terrain_dirs: tuple[Path, ...] = (BUNDLED_TERRAINS,)  # the terrain command reads files only inside these
    max_upload_bytes: int = MAX_UPLOAD_BYTES  # terrain uploads and files; zenoh refuses larger messages too
    # foot impedances, touch-down sensing and posture: the swings land on a loaded terrain's map and feel
    # for the ground (the terrain scenario's controller); it costs ~0.3 ms of the 2 ms tick
    compliance: bool = True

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


class Backend:
    """Sim + controller + Zenoh. ``with Backend(...) as b: b.run(stop_event)``."""

    def __init__(
        self,
        config: ServiceConfig,
        link: LinkOptions,
        geom: RobotGeometry = REFERENCE,
        *,
        ground_loader: GroundLoader | None = None,
    ) -> None:
        self.config = config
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
        self.controller = Controller(
            geom,
            control_dt_s=self.sim.config.control_dt_s,
            compliance_config=ComplianceConfig(enabled=config.compliance),
            posture_config=PostureConfig(),
            planner_runner=ProcessRunner(),  # steps planned ahead in a worker process, off the tick
        )
        self.frame = self.sim.read()
        self.controller.reset(self.frame)
        self._command = Command()
        self._velocity_heard_s: float | None = None  # monotonic time of the last velocity command
        self._velocity_stamp_s: float | None = None
        self._acknowledge = False  # a command took effect this tick: its state goes out at once
        self._lease = ControlLease(config.lease_timeout_s)
        self._intake = Intake(dataclasses.replace(config.intake, inbox_size=config.inbox_size))
        self._pacer = Pacer(self.controller.control_dt_s, config.speed)
        self.ticks = 0
        self._description = protocol.encode(self._describe())
        self._config_bytes = protocol.encode(self._config_message())
        self._map_bytes = protocol.encode(map_message(None, None))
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
            self._publisher = StatePublisher(self._session, self.keys, config.state_rate_hz)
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
        self._publisher.close()
        self._terrain.close()
        self._token.undeclare()
        self._session.close()
        self._session = None  # type: ignore[assignment]
        self.controller.close()

    def _terrain_stage(self, job: TerrainJob, stage: str) -> None:
        """The terrain worker's thread: a job entered a stage (an event for the uploader's progress)."""
        what = STAGE_TEXT.get(stage, stage)
        self._async_events.append(
            self._loop_event("terrain", f"terrain {job.name}: {what}", operator=job.operator, stage=stage)
        )

    def _on_map_query(self, query: zenoh.Query) -> None:
        """Zenoh callback: the loaded ground, or with ``source=lidar`` the map the robot's sweeps built."""
        if _selector_parameters(str(query.parameters)).get("source") != "lidar":
            query.reply(query.key_expr, self._map_bytes)
        elif self._mapped_bytes is None:
            query.reply_err(protocol.encode({"v": V, "reason": "no LIDAR sweep yet: send cmd/lidar first"}))
        else:
            query.reply(query.key_expr, self._mapped_bytes)

    def _on_terrain_upload(self, query: zenoh.Query) -> None:
        """Zenoh callback: hand the upload to the terrain worker; the reply comes when it is swapped in or refused."""
        params = _selector_parameters(str(query.parameters))
        size = len(query.payload) if query.payload is not None else 0
        data = query.payload.to_bytes() if query.payload is not None and size <= self.config.max_upload_bytes else b""

        def reply(accepted: bool, body: dict) -> None:
            try:
                payload = protocol.encode(body)
            except (TypeError, ValueError):  # never leave a query unanswered: the reason alone
                accepted, payload = (
                    False,
                    protocol.encode({"v": V, "accepted": False, "reason": str(body.get("reason"))}),
                )
            if accepted:
                query.reply(query.key_expr, payload)
            else:
                query.reply_err(payload)
            query.drop()

        start: tuple[float, float, float] | None = None
        if any(k in params for k in ("x_m", "y_m", "yaw_rad")):
            try:
                start = tuple(float(params.get(k, 0.0)) for k in ("x_m", "y_m", "yaw_rad"))  # type: ignore[assignment]
                if not all(math.isfinite(v) and abs(v) <= protocol.MAX_RESET_OFFSET_M for v in start):  # type: ignore[union-attr]
                    raise ValueError
            except ValueError:
                reason = "start pose x_m, y_m, yaw_rad must be finite numbers within 1000 m"
                reply(False, {"v": V, "accepted": False, "reason": reason})
                return
        roi: tuple[float, float, float, float] | None = None
        if "roi" in params:
            try:
                roi = tuple(float(v) for v in params["roi"].split(","))  # type: ignore[assignment]
                if len(roi) != 4 or not all(math.isfinite(v) for v in roi) or not (roi[0] < roi[1] and roi[2] < roi[3]):
                    raise ValueError
            except ValueError:
                reply(False, {"v": V, "accepted": False, "reason": "roi must be x0,x1,y0,y1 [m] with x0 < x1, y0 < y1"})
                return
        name = params.get("name", "upload")
        try:
            operator = self.keys.terrain_sender(str(query.key_expr))  # who, from the key the ACL let them use
        except ProtocolError as err:
            reply(False, {"v": V, "accepted": False, "reason": str(err)})
            return
        if size > self.config.max_upload_bytes:  # not copied out of zenoh's buffer
            reason = f"{name}: {size:,} bytes is over the {self.config.max_upload_bytes:,} byte limit"
            reply(False, {"v": V, "accepted": False, "reason": reason})
            return
        holder = self._lease.holder  # a peek to refuse early; the loop checks again before swapping
        if holder is not None and holder != operator:
            reply(
                False,
                {"v": V, "accepted": False, "reason": f"control is held by {holder!r}; you ({operator!r}) can watch"},
            )
            return
        self._terrain.submit(TerrainJob(name, data, None, start, reply, operator, roi))  # type: ignore[arg-type]

    def load_terrain_now(self, path: Path, start_xy_yaw: tuple[float, float, float] | None = None) -> None:
        """Load a terrain file before the loop starts (``--terrain``), at ``start_xy_yaw`` (default: a bundled
        sample's documented start, else the best start pose found); ValueError / OSError saying why."""
        start_xy_yaw = start_xy_yaw or documented_start(path)
        outcome: list[tuple[bool, dict]] = []
        self._terrain.submit(
            TerrainJob(path.name, None, path, start_xy_yaw, lambda ok, body: outcome.append((ok, body)))
        )
        while not outcome:
            time.sleep(0.01)
            self._apply_terrain_results()
        ok, body = outcome[0]
        if not ok:
            raise ValueError(body["reason"])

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
            urgent=self._take_acknowledge(),  # the state that shows a command goes out at once
            inline=estopped,  # and one that shows an e-stop, from this thread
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
        observed = int(self._lidar.mapped.observed.sum())
        message = f"LIDAR sweep done: {self._lidar.swept_points} points, {observed} map cells observed"
        return [self._loop_event("lidar", message)]

    def _apply_terrain_results(self) -> None:
        """Swap in a terrain the worker has made ready (or pass on its refusal)."""
        while self._terrain.results:
            result = self._terrain.results.popleft()
            job = result.job
            holder = self._lease.holder
            if result.sim is not None and holder is not None and holder != job.operator:
                result = TerrainResult(job, None, f"control is held by {holder!r}; you ({job.operator!r}) can watch")
            if result.sim is None:
                short = f"terrain {job.name} of {job.operator} refused; the reason went to them alone"
                self._async_events.append(self._loop_event("refused", short, command="terrain", operator=job.operator))
                job.reply(False, {"v": V, "accepted": False, "reason": result.reason, **result.details})
                continue
            self._lidar.stop(self.sim)
            self._lidar.reset_map()
            self._mapped_bytes = None
            self.sim = result.sim
            assert job.start_xy_yaw is not None
            self.frame = self.sim.reset(*self.sim.standing_pose(*job.start_xy_yaw), time_s=self.frame.time_s)
            self.controller.reset(self.frame)
            self.controller.set_terrain(result.metrics)
            self.controller.set_stairs(result.stairs)
            self._command = Command()
            self._velocity_heard_s = self._velocity_stamp_s = None
            self.terrain_name = job.name
            assert self.sim.ground is not None
            self._map_bytes = result.map_bytes
            ny, nx = self.sim.ground.shape
            message = f"terrain {job.name} loaded ({nx} x {ny} cells) in {result.load_s:.2f} s; robot standing"
            self._async_events.append(self._loop_event("terrain", message, operator=job.operator, command="terrain"))
            job.reply(
                True,
                {
                    "v": protocol.PROTOCOL_VERSION,
                    "accepted": True,
                    "name": job.name,
                    "shape": [ny, nx],
                    "load_s": result.load_s,
                    "start_xy_yaw": list(job.start_xy_yaw),
                },
            )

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
        lost = self._lease.lapse(now)
        if lost is not None:
            events.append(self._loop_event("lease", f"control lease of {lost!r} lapsed (silent)"))
        return events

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
                events += self._refusal(item, "estop", str(err), now)
                continue
            message = self._apply(command, item.received_s)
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
                events += self._refusal(item, name, str(err), now, operator)
                continue
            if message is not None:
                events.append(self._loop_event(name, message, operator=command.operator, command=name))
        for sender, count, summary in self._intake.refusal_summaries(now):
            events.append(self._loop_event("refused", summary, operator=sender, command="summary", count=count))
        report = self._intake.drop_report(now)
        if report is not None:
            events.append(self._loop_event("dropped", report, counts=dict(self._intake.counts)))
        return events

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
            "lidar_scan": True,  # cmd/lidar sweeps
            "compliance": cfg.compliance,  # the swings feel for the ground and plan on a loaded terrain's map
        }


def _selector_parameters(text: str) -> dict[str, str]:
    """``name=a.pcd;x_m=1`` or ``name=a.pcd&x_m=1`` -> {"name": "a.pcd", "x_m": "1"}."""
    pairs = [p.partition("=") for p in text.replace("&", ";").split(";") if p]
    return {urllib.parse.unquote(key): urllib.parse.unquote(value) for key, _, value in pairs}


def run_backend(
    config: ServiceConfig,
    link: LinkOptions,
    stop: threading.Event,
    duration_s: float | None = None,
    *,
    terrain: Path | None = None,
    ground_loader: GroundLoader | None = None,
) -> Backend:
    """Open (on ``terrain`` if given), run until stopped, close."""
    with Backend(config, link, ground_loader=ground_loader) as backend:
        if terrain is not None:
            backend.load_terrain_now(terrain)
            print(f"terrain {terrain.name} loaded", flush=True)
        backend.run(stop, duration_s)
    return backend
