"""The console's terrain loads: an upload or a bundled sample sent to the backend, a reload of the last file
with the operator's start pose or ROI, and what the page shows of the outcome.

The query runs on the console's worker thread; what it changes on the page runs on the console loop
(``console.post``). A load shows, in the Terrain tab of the operator who made it, one line per stage
(sending, then the backend's ``terrain`` events with a ``stage``, then loaded or refused) with the
details folded away; a refusal that carries the cloud's ``overview`` (no place to stand) keeps it drawn.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from backend.wire.client import QueryError
from backend.wire.protocol import MAX_UPLOAD_BYTES, ProtocolError, decode_grid
from console import terrain_view as tv

if TYPE_CHECKING:
    from console.app import Console
    from console.panels import OperatorPanel

UPLOAD_TIMEOUT_S = 60.0
REASON_CHARS = 120  # a refusal's reason in the status line and the notification (the whole in the details)
CAMERA_BACK_M, CAMERA_UP_M = 2.8, 1.8  # the camera after a load: behind and above the start, looking at it


class TerrainLoads:
    """Loads for a console; ``last`` is the file most recently sent (name, bytes), for reloads."""

    def __init__(self, console: Console) -> None:
        self.console = console
        self.last: tuple[str, bytes] | None = None
        self.last_upload: dict[str, Any] | None = None  # for tests and benchmarks
        self._loading: dict[str, OperatorPanel] = {}  # file name -> the panel whose load it is

    def upload(self, panel: OperatorPanel, name: str, content: bytes, start: dict[str, float] | None = None,
               roi: tuple[float, float, float, float] | None = None) -> None:  # fmt: skip
        """Send a file (on the worker thread); ``start``: x_m, y_m, yaw_rad; ``roi``: x0, x1, y0, y1 [m]."""
        note = f"load:{name}"
        panel.notices.post(f"Loading {name}: {len(content) / 1e6:.2f} MB to the backend...", color="blue",
                           sticky=note, loading=True)  # fmt: skip
        panel.terrain.show_outcome(f"{name}: sending {len(content) / 1e6:.2f} MB to the backend", "")
        received_s = time.monotonic()
        self.console.submit(lambda: self._send(panel, note, name, content, received_s, start, roi))

    def reload(self, panel: OperatorPanel, start: dict[str, float] | None,
               roi: tuple[float, float, float, float] | None) -> None:  # fmt: skip
        """The last file again, with this start pose or ROI."""
        if self.last is None:
            panel.terrain.show_outcome("no terrain file sent yet: upload one or load a sample", "")
            return
        name, content = self.last
        self.upload(panel, name, content, start, roi)

    def stage(self, event: dict[str, Any]) -> None:
        """A backend ``terrain`` event with a ``stage`` (console loop): the uploader's status line."""
        name = str(event.get("message", "")).removeprefix("terrain ").split(":", 1)[0]
        panel = self._loading.get(name)
        if panel is not None:
            panel.terrain.show_outcome(str(event.get("message", "")), "")

    def picked(self, tab: Any, origin: tuple[float, float, float], direction: tuple[float, float, float]) -> None:
        """A click on the terrain while picking (a viser callback): where it meets the ground, on the loop."""

        def place() -> None:
            terrain_map = self.console.terrain_map
            grid = decode_grid(terrain_map) if terrain_map.get("kind") == "grid" else None
            ground_z = float(np.nanmin(grid["heights"])) if grid is not None else 0.0
            point = tv.ray_ground_point(np.asarray(origin), np.asarray(direction), grid, ground_z)
            tab.place(None if point is None else (float(point[0]), float(point[1])))

        self.console.post(place)

    # ------------------------------------------------------------ worker thread

    def _send(self, panel: OperatorPanel, note: str, name: str, content: bytes,
              received_s: float, start: dict[str, float] | None,
              roi: tuple[float, float, float, float] | None) -> None:  # fmt: skip
        t0 = time.monotonic()
        reason = "the file is empty" if not content else None
        if len(content) > MAX_UPLOAD_BYTES:
            reason = f"the file is larger than {MAX_UPLOAD_BYTES // 2**20} MiB"
        reply: dict[str, Any] = {}
        new_map: dict[str, Any] | None = None
        if reason is None:
            self.last = (name, content)
            params: dict[str, Any] = dict(start or {})
            if roi is not None:
                params["roi"] = ",".join(f"{v:.3f}" for v in roi)
            self._loading[name] = panel
            try:
                reply = self.console.robot.upload_terrain(content, name, params, user=panel.operator.user,
                                                          timeout_s=UPLOAD_TIMEOUT_S)  # fmt: skip
                new_map = self.console.robot.query("map", timeout_s=UPLOAD_TIMEOUT_S)
            except QueryError as err:
                reason, reply = str(err).split(": ", 1)[-1], err.body
            except ProtocolError as err:
                reason = str(err)
        replied_s = time.monotonic()
        self.console.post(lambda: self._show(panel, note, name, content, reply, new_map, reason, t0, received_s,
                                             replied_s))  # fmt: skip

    # ------------------------------------------------------------ console loop

    def _show(self, panel, note, name, content, reply, new_map, reason, t0, received_s, replied_s) -> None:
        console = self.console
        self._loading.pop(name, None)
        if new_map is not None:
            with console.server.atomic():
                console.scene.set_terrain(new_map)
                self.draw_overlay(new_map.get("overview"), new_map.get("start_poses") or [], new_map)
            console.terrain_map = new_map
            console.server.flush()
        elif reply.get("overview"):
            with console.server.atomic():
                self.draw_overlay(reply["overview"], [], console.terrain_map)
        shown_s = time.monotonic()
        self.last_upload = {
            "name": name, "bytes": len(content), "accepted": reason is None, "reason": reason,
            "query_s": replied_s - t0, "upload_to_shown_s": shown_s - received_s,
        }  # fmt: skip
        if reason is None:
            start = reply.get("start_xy_yaw")
            poses = new_map.get("start_poses") or [] if new_map else []
            panel.notices.clear(note)
            panel.notify(f"Terrain {name} loaded ({len(content) / 1e6:.2f} MB in {shown_s - received_s:.1f} s)",
                         color="green")  # fmt: skip
            line = f"terrain: **{name}** loaded in {shown_s - received_s:.1f} s"
            if start is not None:
                line += f"; robot at x {start[0]:.2f}, y {start[1]:.2f} m, yaw {math.degrees(start[2]):.0f} deg"
            panel.terrain.show_outcome(line, _details(new_map or {}))
            for p in console.panels():
                p.terrain.metrics.content = console.metrics_markdown(new_map or {})
                p.terrain.show_world(poses, (new_map or {}).get("roi_m"), start)
                if start is not None:
                    _look_at(p.client, start, _ground_z(new_map or {}, start))
        else:
            short = tv.one_line(reason.removeprefix(f"{name}: "), REASON_CHARS)
            panel.notices.clear(note)
            panel.notify(f"Terrain {name} refused: {short}")
            overview = reply.get("overview")
            kept = "; the overview is drawn" if overview else ""
            panel.terrain.show_outcome(f"**{name} refused:** {short} (the terrain is unchanged{kept})",
                                       _refusal_details(reason, reply))  # fmt: skip
            if overview:
                panel.terrain.show_world([], overview.get("roi_m"), None)

    def draw_overlay(self, overview: dict[str, Any] | None, poses: list[dict[str, float]],
                      terrain_map: dict[str, Any]) -> None:  # fmt: skip
        grid = decode_grid(terrain_map) if terrain_map.get("kind") == "grid" else None
        ground_z = float(np.nanmin(grid["heights"])) if grid is not None else 0.0

        def height_at(x: float, y: float) -> float:
            return _ground_z(terrain_map, (x, y, 0.0)) if grid is not None else ground_z

        self.console.overlay.draw(overview, poses, ground_z, height_at)


def _ground_z(terrain_map: dict[str, Any], start: Any) -> float:
    """The map's height under (x, y) of ``start``, or its lowest, or 0 on flat ground."""
    grid = decode_grid(terrain_map) if terrain_map.get("kind") == "grid" else None
    if grid is None:
        return 0.0
    h, res = grid["heights"], grid["resolution_m"]
    x0, y0 = grid["first_centre_xy_m"]
    i, j = round((start[1] - y0) / res), round((start[0] - x0) / res)
    if 0 <= i < h.shape[0] and 0 <= j < h.shape[1] and np.isfinite(h[i, j]):
        return float(h[i, j])
    return float(np.nanmin(h))


def _look_at(client: viser.ClientHandle, start: list[float], ground_z: float) -> None:
    """Point a browser's camera at the robot's new start, from behind it."""
    x, y, yaw = start
    target = np.array([x, y, ground_z + 0.45])
    position = target + np.array([-CAMERA_BACK_M * math.cos(yaw), -CAMERA_BACK_M * math.sin(yaw), CAMERA_UP_M])
    try:
        client.camera.look_at = tuple(target)
        client.camera.position = tuple(position)
    except AssertionError:
        pass  # the browser has not reported its camera yet


def _details(terrain_map: dict[str, Any]) -> str:
    lines = [f"- {note}" for note in terrain_map.get("load_notes", [])]
    roi = terrain_map.get("roi_m")
    if roi:
        lines.append(f"- ROI x [{roi[0]:.1f}, {roi[1]:.1f}] y [{roi[2]:.1f}, {roi[3]:.1f}] m")
    if terrain_map.get("interpolated_fraction") is not None:
        lines.append(f"- interpolated: {terrain_map['interpolated_fraction']:.0%} of the known cells")
    lines.append(f"- start poses found: {len(terrain_map.get('start_poses') or [])}")
    return "  \n".join(lines)


def _refusal_details(reason: str, reply: dict[str, Any]) -> str:
    lines = [f"- {reason}"]
    summary = reply.get("summary") or {}
    lines += [f"- {note}" for note in summary.get("notes", [])]
    if summary.get("point_spacing_m") is not None:
        lines.append(f"- points used: {summary.get('points_used')}, spacing {summary['point_spacing_m']:.3g} m")
    return "  \n".join(lines)
