"""A top-down map over the 3D view: terrain, robot and heading, its trail, the ROI and the start poses.

A small image (``MAP_PX`` square, north up, +x to the right) rendered in numpy,
encoded as PNG and shown in the lower-left corner of the 3D view (one shared
``add_html`` element whose ``position: fixed`` box ignores the pointer, like
the link banner, :mod:`console.alerts`): a second viser camera would cost every
browser another WebGL render of the scene, and an image in the panel scrolls
out of sight below the controls. The console loop calls :meth:`Minimap.track`
with every state it draws (cheap: it appends to the trail) and
:meth:`Minimap.show` at ``MINIMAP_HZ``, which redraws only when something
shown changed; the backend's tick never sees it.

The map's square (:class:`MapFrame`) encloses the terrain grid, the trail, the
robot, the ROI and the start poses, snapped to ``SNAP_M`` so it (and the
terrain raster under it) changes only when the robot leaves it.
"""

from __future__ import annotations

import base64
import itertools
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import imageio.v3 as iio  # viser's own image encoder (a dependency of viser)
import numpy as np
import viser

from backend.wire.protocol import decode_grid
from console import geometry as g
from console.scene import Tint

MAP_PX = 200  # image side [px]
MINIMAP_HZ = 3.0  # redraws per second (only when something changed)
MIN_SPAN_M = 4.0  # the smallest square shown [m]
SNAP_M = 1.0  # the square's centre and side snap to this [m]
MARGIN_M = 1.0  # room kept around what the map shows [m]
TRAIL_STEP_M = 0.02  # a trail point every this much travel [m]
TRAIL_POINTS = 4000  # ~80 m of trail
TELEPORT_M = 0.5  # a body this far from the trail's end in one state was moved (reset, start pose): a new trail
ROBOT_RADIUS_M = 0.18  # drawn body radius [m] (at least ROBOT_MIN_PX): small enough to leave the trail seen
ROBOT_MIN_PX = 4
HEADING_PX = 12
COLORS = {
    "ground": (214, 210, 200), "grid_line": (190, 186, 176), "unknown": (235, 235, 235),
    "trail": (30, 90, 200), "robot": (230, 90, 20), "heading": (120, 20, 0), "roi": (230, 40, 40),
    "pose": (40, 170, 80), "best": (20, 120, 255), "grey": (130, 130, 130), "estop": (220, 20, 20),
}  # fmt: skip
Rgb = tuple[int, int, int]
CAPTION = "map, north up: trail blue, ROI red, starts green (best blue)"
_BOX_STYLE = (
    "position:fixed;left:12px;bottom:12px;z-index:9000;pointer-events:none;background:#fffd;padding:4px;"
    "border-radius:6px;box-shadow:0 2px 8px #0005;font:11px sans-serif;color:#333;"
)


@dataclass(frozen=True)
class MapFrame:
    """The world square shown: lower-left corner ``(x0_m, y0_m)``, side ``span_m``, ``px`` pixels a side."""

    x0_m: float
    y0_m: float
    span_m: float
    px: int = MAP_PX

    @property
    def m_per_px(self) -> float:
        return self.span_m / self.px

    def pixels(self, xy_m: Any) -> np.ndarray:
        """(n, 2) world points [m] -> (n, 2) float (column, row), row 0 at the top (+y up)."""
        xy = np.atleast_2d(np.asarray(xy_m, dtype=float))[:, :2]
        col = (xy[:, 0] - self.x0_m) / self.m_per_px
        row = self.px - (xy[:, 1] - self.y0_m) / self.m_per_px
        return np.column_stack([col, row])

    def centres_m(self) -> tuple[np.ndarray, np.ndarray]:
        """World x, y [m] of every pixel centre, each (px, px) indexed [row, column]."""
        k = (np.arange(self.px) + 0.5) * self.m_per_px
        return np.meshgrid(self.x0_m + k, self.y0_m + self.span_m - k, indexing="xy")


def frame_around(xy_m: Any, min_span_m: float = MIN_SPAN_M) -> MapFrame:
    """The snapped square enclosing the points (n, 2) [m] with ``MARGIN_M`` around them."""
    pts = np.atleast_2d(np.asarray(xy_m, dtype=float))[:, :2]
    pts = pts[np.isfinite(pts).all(axis=1)]
    if not len(pts):
        pts = np.zeros((1, 2))
    lo, hi = pts.min(axis=0) - MARGIN_M, pts.max(axis=0) + MARGIN_M
    span = max(min_span_m, float(np.max(hi - lo)) + SNAP_M)  # + SNAP_M: the snapped centre still covers
    span = SNAP_M * math.ceil(span / SNAP_M)
    centre = SNAP_M * np.round((lo + hi) / 2.0 / SNAP_M)
    return MapFrame(float(centre[0] - span / 2), float(centre[1] - span / 2), span)


def grid_corners(grid: dict[str, Any]) -> np.ndarray:
    """The (2, 2) world corners [m] of a decoded grid (``decode_grid``)."""
    rows, cols = grid["heights"].shape
    x0, y0 = grid["first_centre_xy_m"]
    res = grid["resolution_m"]
    return np.array([[x0, y0], [x0 + (cols - 1) * res, y0 + (rows - 1) * res]])


def terrain_image(frame: MapFrame, grid: dict[str, Any] | None) -> np.ndarray:
    """(px, px, 3) uint8: flat ground with 1 m grid lines, or the grid's heights (viridis, nearest cell);
    cells unknown or outside the grid light grey."""
    xs, ys = frame.centres_m()
    image = np.empty((frame.px, frame.px, 3), dtype=np.uint8)
    if grid is None:
        image[:] = COLORS["ground"]
        near_line = (np.abs(xs - np.round(xs)) < frame.m_per_px / 2) | (np.abs(ys - np.round(ys)) < frame.m_per_px / 2)
        image[near_line] = COLORS["grid_line"]
        return image
    h = grid["heights"]
    rows, cols = h.shape
    x0, y0 = grid["first_centre_xy_m"]
    res = grid["resolution_m"]
    j = np.round((xs - x0) / res).astype(int)
    i = np.round((ys - y0) / res).astype(int)
    inside = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
    heights = np.full(xs.shape, np.nan)
    heights[inside] = h[i[inside], j[inside]]
    finite = h[np.isfinite(h)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    image[:] = g.height_colors(heights, lo, hi if hi > lo else lo + 1.0)
    image[~np.isfinite(heights)] = COLORS["unknown"]
    return image


def stamp(image: np.ndarray, centres_px: np.ndarray, radius_px: float, rgb: Rgb) -> None:
    """Paint discs of ``radius_px`` at (n, 2) (column, row) pixel centres; parts off the image are dropped."""
    px = image.shape[0]
    r = max(0.5, radius_px)
    k = math.ceil(r)
    offsets = np.array([(dc, dr) for dr in range(-k, k + 1) for dc in range(-k, k + 1) if dc * dc + dr * dr <= r * r])
    cells = (np.floor(np.asarray(centres_px, dtype=float))[:, None, :] + offsets[None]).reshape(-1, 2).astype(int)
    ok = (cells >= 0).all(axis=1) & (cells < px).all(axis=1)
    image[cells[ok, 1], cells[ok, 0]] = rgb


def polyline(image: np.ndarray, points_px: np.ndarray, width_px: float, rgb: Rgb) -> None:
    """Paint a polyline through (n, 2) pixel points, ``width_px`` wide (sampled every half pixel)."""
    pts = np.asarray(points_px, dtype=float)
    if len(pts) == 1:
        stamp(image, pts, width_px / 2, rgb)
        return
    samples = []
    for a, b in itertools.pairwise(pts):
        n = max(2, int(np.ceil(2 * np.hypot(*(b - a)))) + 1)
        samples.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    if samples:
        stamp(image, np.concatenate(samples), width_px / 2, rgb)


def render(base: np.ndarray, frame: MapFrame, *, trail_xy_m: Any = (), body_xy_m: Any = None, yaw_rad: float = 0.0,
           roi_m: tuple[float, float, float, float] | None = None, start_poses: list[dict[str, float]] = (),
           robot_rgb: Rgb = COLORS["robot"]) -> np.ndarray:  # fmt: skip
    """The map: ``base`` (the terrain raster of ``frame``) with the ROI (x_min, y_min, x_max, y_max) [m], the
    start poses (the first, the best, in blue), the trail and the robot with a heading tick drawn on a copy."""
    image = base.copy()
    if roi_m is not None:
        x0, y0, x1, y1 = roi_m
        polyline(image, frame.pixels([(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]), 2.0, COLORS["roi"])
    for k, pose in enumerate(start_poses):
        at = frame.pixels([(pose["x_m"], pose["y_m"])])
        yaw = float(pose.get("yaw_rad", 0.0))
        tip = at + HEADING_PX * 0.7 * np.array([[math.cos(yaw), -math.sin(yaw)]])
        color = COLORS["best"] if k == 0 else COLORS["pose"]
        polyline(image, np.vstack([at, tip]), 2.0, color)
        stamp(image, at, 3.0, color)
    trail = np.asarray(trail_xy_m, dtype=float).reshape(-1, 2)
    if len(trail) >= 1:
        polyline(image, frame.pixels(trail), 2.0, COLORS["trail"])
    if body_xy_m is not None:
        at = frame.pixels([body_xy_m[:2]])
        radius = max(ROBOT_MIN_PX, ROBOT_RADIUS_M / frame.m_per_px)
        stamp(image, at, radius, robot_rgb)
        tip = at + max(HEADING_PX, 1.6 * radius) * np.array([[math.cos(yaw_rad), -math.sin(yaw_rad)]])
        polyline(image, np.vstack([at, tip]), 3.0, COLORS["heading"])
    return image


def png_bytes(image: np.ndarray) -> bytes:
    """The (px, px, 3) uint8 image as PNG."""
    return iio.imwrite("<bytes>", image, extension=".png")


def minimap_html(png: bytes) -> str:
    """The overlay: the PNG as a data URL in a fixed box at the view's lower left, with its caption."""
    data = base64.b64encode(png).decode("ascii")
    return (f'<div class="hexapod-minimap" style="{_BOX_STYLE}"><img alt="map" src="data:image/png;base64,{data}" '
            f'style="display:block;width:{MAP_PX}px;height:{MAP_PX}px"><div>{CAPTION}</div></div>')  # fmt: skip


class Minimap:
    """The map's overlay in a GUI (shared by every browser); the console loop is its only writer."""

    def __init__(self, gui: viser.GuiApi, order: float | None = None) -> None:
        self._grid: dict[str, Any] | None = None
        self._terrain_map: dict[str, Any] | None = None
        self._trail: deque[tuple[float, float]] = deque(maxlen=TRAIL_POINTS)
        self._body: tuple[float, float, float] | None = None  # x, y [m], yaw [rad]
        self._frame: MapFrame | None = None
        self._base: np.ndarray | None = None
        self._drawn_key: tuple | None = None
        self.redraws = 0
        self.image = np.zeros((MAP_PX, MAP_PX, 3), dtype=np.uint8)
        self.image[:] = COLORS["unknown"]
        self.png = png_bytes(self.image)
        self.handle = gui.add_html(minimap_html(self.png), order=order)

    @property
    def frame(self) -> MapFrame | None:
        return self._frame

    @property
    def trail_xy_m(self) -> np.ndarray:
        return np.asarray(self._trail, dtype=float).reshape(-1, 2)

    def track(self, state: dict[str, Any]) -> None:
        """Note the body's pose from a state message; a trail point each ``TRAIL_STEP_M`` of travel, a new
        trail after a jump of ``TELEPORT_M`` (a state from before a reset may come after its event)."""
        x, y = (float(v) for v in state["body"]["pos_m"][:2])
        self._body = (x, y, g.yaw_of(state["body"]["quat_wxyz"]))
        step = math.hypot(x - self._trail[-1][0], y - self._trail[-1][1]) if self._trail else math.inf
        if self._trail and step >= TELEPORT_M:
            self._trail.clear()
        if not self._trail or step >= TRAIL_STEP_M:
            self._trail.append((x, y))

    def clear_trail(self) -> None:
        """Forget the trail (after a reset)."""
        self._trail.clear()

    def show(self, terrain_map: dict[str, Any], roi_m: tuple[float, float, float, float] | None,
             start_poses: list[dict[str, float]], tint: str = Tint.NORMAL) -> bool:  # fmt: skip
        """Redraw when anything shown changed; True when it sent a new image."""
        if terrain_map is not self._terrain_map:
            self._terrain_map = terrain_map
            self._grid = decode_grid(terrain_map)
            self._frame = None
        body = self._body
        key = (id(terrain_map), roi_m, tuple(tuple(sorted(p.items())) for p in start_poses), tint,
               None if body is None else tuple(round(v, 3) for v in body), len(self._trail),
               self._trail[-1] if self._trail else None)  # fmt: skip
        if key == self._drawn_key:
            return False
        self._drawn_key = key
        extent = [*(self._trail or [(0.0, 0.0)]), *([body[:2]] if body else [])]
        if self._grid is not None:
            extent += list(grid_corners(self._grid))
        if roi_m is not None:
            extent += [roi_m[:2], roi_m[2:]]
        extent += [(p["x_m"], p["y_m"]) for p in start_poses]
        wanted = frame_around(extent)
        if self._frame is None or not _contains(self._frame, wanted):
            self._frame, self._base = wanted, terrain_image(wanted, self._grid)
        assert self._base is not None
        color = COLORS["grey"] if tint == Tint.GREY else COLORS["estop"] if tint == Tint.ESTOP else COLORS["robot"]
        self.image = render(self._base, self._frame, trail_xy_m=self.trail_xy_m,
                            body_xy_m=None if body is None else body[:2], yaw_rad=0.0 if body is None else body[2],
                            roi_m=roi_m, start_poses=start_poses, robot_rgb=color)  # fmt: skip
        self.png = png_bytes(self.image)
        self.handle.content = minimap_html(self.png)
        self.redraws += 1
        return True


def _contains(outer: MapFrame, inner: MapFrame) -> bool:
    """Whether ``outer`` covers ``inner`` and is not far bigger (then the map would show the robot too small)."""
    return (outer.x0_m <= inner.x0_m and outer.y0_m <= inner.y0_m and outer.span_m <= 2.0 * inner.span_m
            and outer.x0_m + outer.span_m >= inner.x0_m + inner.span_m
            and outer.y0_m + outer.span_m >= inner.y0_m + inner.span_m)  # fmt: skip
