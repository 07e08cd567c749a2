"""Pure helpers of the console's terrain view: where a click meets the ground, the ROI box and start-pose
arrows as line segments, the operator's typed numbers, and one-line messages. No viser, no Zenoh."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from backend.wire.protocol import decode_grid

Array = np.ndarray

MESSAGE_CHARS = 140  # a notification or status line: longer text goes to the details
POSE_ARROW_M = 0.5
RAY_STEP_CELLS = 0.5
MAX_RAY_M = 500.0


def one_line(text: str, limit: int = MESSAGE_CHARS) -> str:
    """The first line of ``text``, cut to ``limit`` characters (an ellipsis says it was cut)."""
    first = str(text).strip().splitlines()[0] if str(text).strip() else ""
    return first if len(first) <= limit else first[: limit - 1].rstrip() + "…"


def parse_numbers(text: str, count: int, what: str) -> tuple[float, ...]:
    """``count`` finite numbers separated by commas or spaces; ValueError with a one-line reason otherwise."""
    parts = [p for p in str(text).replace(",", " ").split() if p]
    if len(parts) != count:
        raise ValueError(f"{what} needs {count} numbers, got {len(parts)}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"{what}: {text!r} is not {count} numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{what}: numbers must be finite")
    return values


def parse_start(text: str) -> dict[str, float]:
    """``x, y, yaw`` [m, m, deg] -> the backend's start-pose fields (yaw in radians)."""
    x, y, yaw_deg = parse_numbers(text, 3, "start x, y, yaw")
    return {"x_m": x, "y_m": y, "yaw_rad": math.radians(yaw_deg)}


def parse_roi(text: str) -> tuple[float, float, float, float]:
    """``x0, x1, y0, y1`` [m] with x0 < x1 and y0 < y1."""
    x0, x1, y0, y1 = parse_numbers(text, 4, "ROI x0, x1, y0, y1")
    if not (x0 < x1 and y0 < y1):
        raise ValueError("ROI needs x0 < x1 and y0 < y1")
    return x0, x1, y0, y1


def roi_centred(roi: tuple[float, float, float, float], x_m: float, y_m: float) -> tuple[float, float, float, float]:
    """The same-sized ROI moved so its centre is (x, y)."""
    hx, hy = 0.5 * (roi[1] - roi[0]), 0.5 * (roi[3] - roi[2])
    return x_m - hx, x_m + hx, y_m - hy, y_m + hy


def ray_ground_point(origin: Array, direction: Array, grid: dict[str, Any] | None, ground_z_m: float) -> Array | None:
    """Where a click's ray (world frame) first meets the ground: the height grid's surface (``decode_grid``
    form; unknown cells are no ground) or, off the grid and on flat ground, the plane z = ``ground_z_m``.
    (x, y, z) [m], or None when the ray never comes down to it."""
    o = np.asarray(origin, dtype=float)
    d = np.asarray(direction, dtype=float)
    d = d / max(float(np.linalg.norm(d)), 1e-12)
    if grid is not None:
        h, res = grid["heights"], float(grid["resolution_m"])
        x0, y0 = grid["first_centre_xy_m"]
        s = np.arange(0.0, MAX_RAY_M, RAY_STEP_CELLS * res)
        p = o + s[:, None] * d
        j = np.round((p[:, 0] - x0) / res).astype(np.int64)
        i = np.round((p[:, 1] - y0) / res).astype(np.int64)
        inside = (i >= 0) & (i < h.shape[0]) & (j >= 0) & (j < h.shape[1])
        z = np.full(len(s), np.nan)
        z[inside] = h[i[inside], j[inside]]
        below = np.isfinite(z) & (p[:, 2] <= z)
        if below.any():
            k = int(np.argmax(below))
            return np.array([p[k, 0], p[k, 1], z[k]])
    if d[2] >= -1e-9:
        return None
    t = (ground_z_m - o[2]) / d[2]
    return None if t < 0 else o + t * d


def roi_segments(roi: tuple[float, float, float, float], z_m: float) -> Array:
    """The ROI box's four edges at height ``z_m`` (4, 2, 3)."""
    x0, x1, y0, y1 = roi
    corners = np.array([[x0, y0, z_m], [x1, y0, z_m], [x1, y1, z_m], [x0, y1, z_m]])
    return np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)


def pose_arrows(poses: list[dict[str, float]], z_m: Array | float) -> Array:
    """One arrow (2, 3) per start pose, from its place along its heading, at heights ``z_m``; (n, 2, 3)."""
    if not poses:
        return np.zeros((0, 2, 3))
    x = np.array([p["x_m"] for p in poses])
    y = np.array([p["y_m"] for p in poses])
    yaw = np.array([p["yaw_rad"] for p in poses])
    z = np.broadcast_to(np.asarray(z_m, dtype=float), x.shape)
    start = np.column_stack([x, y, z])
    end = start + POSE_ARROW_M * np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)])
    return np.stack([start, end], axis=1)


def pose_label(index: int, pose: dict[str, float]) -> str:
    """How a start pose reads in the list: ``#1 x -10.09, y -3.71 m, yaw 180 deg (score 0.90)``."""
    return (
        f"#{index + 1} x {pose['x_m']:.2f}, y {pose['y_m']:.2f} m, yaw {math.degrees(pose['yaw_rad']):.0f} deg "
        f"(score {pose['score']:.2f})"
    )


def terrain_metrics_markdown(terrain_map: dict[str, Any]) -> str:
    """What the map says about the terrain (docs/protocol.md "map")."""
    kind = terrain_map.get("kind", "unknown")
    if kind == "flat":
        return f"terrain metrics: flat floor at z = {float(terrain_map.get('ground_z_m') or 0.0):.2f} m"
    lines = [f"terrain: **{terrain_map.get('name') or kind}**"]
    grid = decode_grid(terrain_map)
    if grid is not None:
        h, res = grid["heights"], grid["resolution_m"]
        lines.append(f"grid {h.shape[1]} x {h.shape[0]} at {res * 100:.0f} cm, "
                     f"height {np.nanmin(h):.2f} .. {np.nanmax(h):.2f} m")  # fmt: skip
    figures = terrain_map.get("metrics") or {}
    for name, label, scale, unit in (("p95_step_m", "step (95 %)", 100, "cm"), ("p95_slope_rad", "slope (95 %)",
                                     57.2958, "deg"), ("p95_roughness_m", "roughness (95 %)", 1000, "mm"),
                                     ("mean_traversability", "traversability (mean)", 1, ""),
                                     ("unknown_fraction", "unknown", 100, "%")):  # fmt: skip
        if isinstance(figures.get(name), (int, float)):
            lines.append(f"{label}: {figures[name] * scale:.1f} {unit}".rstrip())
    stairs = terrain_map.get("stairs")
    if stairs:
        lines.append(f"stairs: {stairs['count']} steps, rise {stairs['rise_m'] * 100:.0f} cm, "
                     f"run {stairs['run_m'] * 100:.0f} cm")  # fmt: skip
    return "  \n".join(lines)
