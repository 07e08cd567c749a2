"""Terrain swaps in a running backend, off the control loop.

A terrain job (an upload through the ``terrain`` query, a ``terrain`` command
naming a file on the backend's machine, or ``--terrain`` at start) goes to one
worker thread, which parses the file, builds the height grid and compiles the
new simulated world (a fresh :class:`SimRobot`: nothing shared with the running
one). The loop picks the result up at a tick boundary: it swaps the world in,
stands the robot at the job's start pose and resets the controller; a failure
leaves the running world untouched, and either way the job's ``reply`` is
called once with what happened. The loop never waits for a file.
"""

from __future__ import annotations

import base64
import collections
import contextlib
import dataclasses
import functools
import mmap
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.control.stairs import StairProfile, stairs_in_map
from backend.loading.files import read_terrain_file
from backend.perception import detect_stairs, terrain_metrics
from backend.perception.metrics import TerrainMetrics, summarise
from backend.perception.readers import text_prefix_problem
from backend.wire import protocol
from backend.world.ground import GroundGrid, NoPlaceToStandError
from backend.world.sim import SimConfig, SimRobot
from robot_model.geometry import RobotGeometry
from robot_model.leg import WorkspaceError
from robot_model.rotations import Array

MAX_UPLOAD_BYTES = protocol.MAX_UPLOAD_BYTES
PENDING_JOBS = 2

# (file bytes, file name, ROI or None, progress=callback(stage)) -> grid, or ValueError saying why
# (NoPlaceToStandError: with the overview to show); backend.world.ground.ground_from_file is one
GroundLoader = Callable[..., GroundGrid]
Reply = Callable[[bool, dict], None]  # (accepted, message body)
Stage = Callable[["TerrainJob", str], None]  # a job entering a stage (terrain_world.STAGES, then "world")


@dataclass(frozen=True)
class TerrainJob:
    name: str
    data: bytes | mmap.mmap | None  # None: read ``path`` in the worker; an mmap: an upload in parts
    path: Path | None  # a resolved path (see backend.loading.files), read in the worker without blocking
    start_xy_yaw: tuple[float, float, float] | None  # None: the terrain's default start
    reply: Reply
    operator: str = protocol.DEFAULT_OPERATOR
    roi_m: tuple[float, float, float, float] | None = None  # None: chosen by the loader


@dataclass(frozen=True)
class TerrainResult:
    job: TerrainJob
    sim: SimRobot | None
    reason: str | None  # why not, when ``sim`` is None
    load_s: float = 0.0
    map_bytes: bytes = b""  # the ``map`` reply for the new terrain, encoded off the loop
    metrics: TerrainMetrics | None = None  # per-cell slope, step, roughness, traversability
    stairs: StairProfile | None = None  # stairs the map shows ahead of the start pose (for the stairs gait)
    details: dict = dataclasses.field(default_factory=dict)  # more for the reply (the overview of a refusal)


class TerrainWorker:
    """One thread that turns terrain jobs into ready-to-use simulated worlds."""

    def __init__(
        self,
        geom: RobotGeometry,
        sim_config: SimConfig,
        loader: GroundLoader | None,
        stage: Stage | None = None,
        *,
        max_upload_bytes: int = MAX_UPLOAD_BYTES,
    ) -> None:
        self._geom, self._sim_config, self._loader = geom, sim_config, loader
        self._stage = stage or (lambda job, name: None)
        self.max_upload_bytes = max_upload_bytes  # uploads and files on disk alike
        self._closed = False
        self._jobs: queue.Queue[TerrainJob | None] = queue.Queue(maxsize=PENDING_JOBS)
        self.results: collections.deque[TerrainResult] = collections.deque()
        self._thread = threading.Thread(target=self._run, name="terrain-loader", daemon=True)
        self._thread.start()

    @property
    def available(self) -> bool:
        return self._loader is not None

    def submit(self, job: TerrainJob) -> str | None:
        """Queue a job. When it cannot even be queued (loading unavailable, too big, busy), its reply is
        called at once and the reason returned."""
        reason = None
        if self._loader is None:
            reason = "terrain loading is not available in this backend"
        elif self._closed:
            reason = "the backend is shutting down"
        elif job.data is not None and len(job.data) > self.max_upload_bytes:
            reason = f"{job.name}: {len(job.data):,} bytes is over the {self.max_upload_bytes:,} byte limit"
        else:
            try:
                self._jobs.put_nowait(job)
            except queue.Full:
                reason = "busy: another terrain is loading, try again in a moment"
        if reason is not None:
            job.reply(False, _refusal(reason))
        return reason

    def close(self) -> None:
        """Refuse the queued jobs, stop a parse in progress (a loader with ``close()``) and end the thread;
        never blocks for long, whatever the loader is doing."""
        self._closed = True
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                break
            if job is not None:
                job.reply(False, _refusal("the backend is shutting down"))
        with contextlib.suppress(queue.Full):
            self._jobs.put_nowait(None)
        close_loader = getattr(self._loader, "close", None)
        if close_loader is not None:
            close_loader()
        self._thread.join(timeout=5.0)
        while self.results:  # made ready or refused but never swapped in: still answered
            self.results.popleft().job.reply(False, _refusal("the backend is shutting down"))

    def _run(self) -> None:
        while (job := self._jobs.get()) is not None:
            t0 = time.monotonic()
            try:
                data = job.data if job.path is None else read_terrain_file(job.path, self.max_upload_bytes)
                if not isinstance(data, bytes) and not getattr(self._loader, "takes_buffers", False):
                    data = bytes(data)  # a loader in this process reads bytes
                assert self._loader is not None
                problem = text_prefix_problem(data, job.name)  # refused at once, without the sandbox's round trip
                if problem is not None:
                    raise ValueError(problem)
                grid = self._loader(data, job.name, job.roi_m, progress=functools.partial(self._stage, job))
                self._stage(job, "world")
                start = job.start_xy_yaw or grid.default_start_xy_yaw
                try:
                    sim = SimRobot(self._geom, self._sim_config, ground=grid, start_xy_yaw=start)
                except WorkspaceError as err:
                    raise ValueError(
                        f"the robot cannot stand at x={start[0]:.2f} m, y={start[1]:.2f} m, yaw={start[2]:.2f} rad "
                        f"on this terrain ({err}); give another start pose"
                    ) from None
                job = dataclasses.replace(job, start_xy_yaw=start)
                metrics = terrain_metrics(grid.elevation)
                map_bytes = protocol.encode(map_message(grid, job.name, metrics=metrics))
                stairs = stairs_in_map(grid.elevation, start)
                self.results.append(TerrainResult(job, sim, None, time.monotonic() - t0, map_bytes, metrics, stairs))
            except Exception as err:  # any failure is this job's refusal; the worker lives on
                reason = str(err).splitlines()[0] if str(err) else type(err).__name__
                reason = reason if job.name in reason else f"{job.name}: {reason}"
                details = overview_details(err) if isinstance(err, NoPlaceToStandError) else {}
                self.results.append(TerrainResult(job, None, reason, time.monotonic() - t0, details=details))


def overview_message(info: dict, points_m: Array | None) -> dict:
    """The whole cloud at a glance (docs/protocol.md "overview"): its bounds, the ROI, thinned points."""
    message = {
        "bounds_min_m": info["overview"]["bounds_min_m"],
        "bounds_max_m": info["overview"]["bounds_max_m"],
        "roi_m": info["roi_m"],
        "points_count": 0 if points_m is None else len(points_m),
    }
    if points_m is not None:
        message["points_b64"] = _b64(points_m)
    return message


def overview_details(err: NoPlaceToStandError) -> dict:
    """A refusal's overview: what the console draws of a cloud the robot cannot stand on."""
    info = err.info
    keys = ("points", "points_used", "point_spacing_m", "roi_m", "resolution_m", "notes")
    return {"overview": overview_message(info, err.overview_points_m), "summary": {k: info[k] for k in keys}}


def _refusal(reason: str) -> dict:
    return {"v": protocol.PROTOCOL_VERSION, "accepted": False, "reason": reason}


def _b64(values: Array) -> str:
    return base64.b64encode(np.asarray(values, dtype="<f4").tobytes()).decode()


def map_message(grid: GroundGrid | None, name: str | None, *, metrics: TerrainMetrics | None = None) -> dict:
    """The ``map`` reply: flat, or the height grid (float32 little-endian, base64, NaN = unknown), with
    per-cell traversability, terrain figures and stairs when ``metrics`` are given, and the raw points if kept."""
    if grid is None:
        return {
            "v": protocol.PROTOCOL_VERSION,
            "kind": "flat",
            "ground_z_m": 0.0,
            "resolution_m": None,
            "heights": None,
        }
    message: dict = {
        "v": protocol.PROTOCOL_VERSION,
        "kind": "grid",
        "name": name,
        "origin_xy_m": grid.first_centre_xy_m.tolist(),
        "resolution_m": grid.resolution_m,
        "shape": list(grid.shape),
        "dtype": "<f4",
        "heights_b64": _b64(grid.heights_m),
    }
    if metrics is not None:
        stairs = detect_stairs(grid.elevation)
        message["traversability_b64"] = _b64(metrics.traversability)
        message["metrics"] = summarise(metrics).to_dict()
        message["stairs"] = None if stairs is None else stairs.to_dict()
    if grid.points_m is not None:
        message["points_count"] = len(grid.points_m)
        message["points_b64"] = _b64(grid.points_m)
    message["start_poses"] = [p.to_dict() for p in grid.start_poses]
    info = grid.info
    if info:
        message["roi_m"] = info.get("roi_m")
        message["interpolated_fraction"] = info.get("interpolated_fraction")
        message["load_notes"] = info.get("notes", [])
        message["overview"] = overview_message(info, grid.overview_points_m)
    return message
