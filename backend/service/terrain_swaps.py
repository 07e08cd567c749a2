"""The backend's terrain swaps: uploads and terrain files handed to the terrain worker, its results swapped in
by the loop, and the map query.

:class:`TerrainSwaps` is a part of :class:`backend.service.backend.Backend`, split out by concept: its methods
use the backend's attributes (``config``, ``keys``, ``sim``, ``frame``, ``controller``, ``_terrain`` (the
worker), ``_lease``, ``_lidar``, ``_async_events``, the cached ``_map_bytes`` / ``_mapped_bytes``). Zenoh
callbacks here only read immutable snapshots and hand jobs to the worker; only the loop thread swaps.
"""

from __future__ import annotations

import math
import time
import urllib.parse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from backend.control.command import Command
from backend.loading.index import documented_start
from backend.loading.worker import TerrainJob, TerrainResult
from backend.recording.channels import Topic
from backend.recording.tap import Tap
from backend.service.upload_parts import PartError, UploadParts, part_fields
from backend.wire import protocol
from backend.wire.protocol import ProtocolError

V = protocol.PROTOCOL_VERSION  # of every reply the backend makes
STAGE_TEXT = {  # a terrain load's stages, as its progress events say them
    "parse": "reading the file",
    "clean": "cleaning the cloud",
    "map": "mapping the region of interest",
    "poses": "looking for places to stand",
    "world": "building the simulated world",
}


def selector_parameters(text: str) -> dict[str, str]:
    """``name=a.pcd;x_m=1`` or ``name=a.pcd&x_m=1`` -> {"name": "a.pcd", "x_m": "1"}."""
    pairs = [p.partition("=") for p in text.replace("&", ";").split(";") if p]
    return {urllib.parse.unquote(key): urllib.parse.unquote(value) for key, _, value in pairs}


class TerrainSwaps:
    """Terrain uploads, files and the map query of the backend (see the module docstring)."""

    config: Any
    keys: Any
    sim: Any
    frame: Any
    controller: Any
    terrain_name: str | None
    _terrain: Any
    _lease: Any
    _lidar: Any
    _async_events: Any
    _map_bytes: bytes
    _recording: Tap
    _mapped_bytes: bytes | None
    _command: Command
    _velocity_heard_s: float | None
    _velocity_stamp_s: float | None
    _loop_event: Callable[..., dict]  # (kind, message, **fields) -> an event message
    _upload_parts: UploadParts

    def _terrain_stage(self, job: TerrainJob, stage: str) -> None:
        """The terrain worker's thread: a job entered a stage (an event for the uploader's progress)."""
        what = STAGE_TEXT.get(stage, stage)
        self._async_events.append(
            self._loop_event("terrain", f"terrain {job.name}: {what}", operator=job.operator, stage=stage)
        )

    def _on_map_query(self, query: zenoh.Query) -> None:
        """Zenoh callback: the loaded ground, or with ``source=lidar`` the map the robot's sweeps built."""
        if selector_parameters(str(query.parameters)).get("source") != "lidar":
            query.reply(query.key_expr, self._map_bytes)
        elif self._mapped_bytes is None:
            query.reply_err(protocol.encode({"v": V, "reason": "no LIDAR sweep yet: send cmd/lidar first"}))
        else:
            query.reply(query.key_expr, self._mapped_bytes)

    def _on_terrain_upload(self, query: zenoh.Query) -> None:
        """Zenoh callback: hand the upload to the terrain worker; the reply comes when it is swapped in or refused."""
        params = selector_parameters(str(query.parameters))
        size = len(query.payload) if query.payload is not None else 0  # nothing is copied out of zenoh yet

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
            part = part_fields(params)
        except (ProtocolError, PartError) as err:
            reply(False, {"v": V, "accepted": False, "reason": str(err)})
            return
        holder = self._lease.holder  # a peek to refuse early; the loop checks again before swapping
        if holder is not None and holder != operator:
            reply(
                False,
                {"v": V, "accepted": False, "reason": f"control is held by {holder!r}; you ({operator!r}) can watch"},
            )
            return
        copy = query.payload.to_bytes if query.payload is not None else bytes
        if part is None:
            reason = self._upload_parts.whole_problem(name, size)
            if reason is not None:  # not copied out of zenoh's buffer
                reply(False, {"v": V, "accepted": False, "reason": reason})
                return
            data: Any = copy()
        else:
            try:
                data = self._upload_parts.take(operator, name, part[0], part[1], size, copy)
            except PartError as err:
                reply(False, {"v": V, "accepted": False, "reason": str(err)})
                return
            if data is None:  # more parts to come
                reply(True, {"v": V, "accepted": True, "name": name, "received": part[1] + size, "size": part[0]})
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
            self._recording.put(Topic.MAP, result.map_bytes)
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
