"""The terrain's overlays in the shared 3D view: the whole cloud's overview, the ROI box, the start poses.

Drawn once per load (or refusal) from the backend's ``map`` message or a refusal's ``overview``
(docs/protocol.md); handles are replaced, never streamed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser

from backend.wire.protocol import decode_floats
from console import terrain_view as tv

COLORS = {"overview": (150, 150, 160), "roi": (230, 40, 40), "pose": (40, 200, 90), "best": (20, 140, 255)}
LIFT_M = 0.02  # overlays float this far above the ground


class TerrainOverlay:
    """Handles for the overview cloud, the ROI box and the start-pose arrows (replaced on every draw)."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.scene = scene
        self._handles: list[Any] = []
        self.roi_m: tuple[float, float, float, float] | None = None
        self.start_poses: list[dict[str, float]] = []

    def clear(self) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles = []
        self.roi_m, self.start_poses = None, []

    def draw(self, overview: dict[str, Any] | None, start_poses: list[dict[str, float]], ground_z_m: float,
             height_at=None) -> None:  # fmt: skip
        """Draw an overview (``bounds_min_m``, ``bounds_max_m``, ``roi_m``, ``points_b64``) and start poses;
        ``height_at(x, y)`` places the arrows on the ground (default ``ground_z_m``)."""
        self.clear()
        if overview is not None:
            if overview.get("points_b64") and overview.get("points_count"):
                pts = decode_floats(overview["points_b64"], (int(overview["points_count"]), 3)).astype(np.float32)
                lo, hi = np.asarray(overview["bounds_min_m"]), np.asarray(overview["bounds_max_m"])
                size = float(max(0.01, min(5.0, np.max(hi[:2] - lo[:2]) / 600.0)))
                self._handles.append(
                    self.scene.add_point_cloud("/terrain/overview", pts, COLORS["overview"], point_size=size)
                )
            roi = overview.get("roi_m")
            if roi is not None:
                self.roi_m = (float(roi[0]), float(roi[1]), float(roi[2]), float(roi[3]))
                self._handles.append(
                    self.scene.add_line_segments(
                        "/terrain/roi", tv.roi_segments(self.roi_m, ground_z_m + LIFT_M), COLORS["roi"], thickness=0.03
                    )
                )
        self.start_poses = list(start_poses)
        if start_poses:
            z = [(height_at(p["x_m"], p["y_m"]) if height_at else ground_z_m) + LIFT_M for p in start_poses]
            arrows = tv.pose_arrows(start_poses, np.asarray(z))
            for name, rows, color in (("best_start_arrow", arrows[:1], "best"), ("start_poses", arrows[1:], "pose")):
                if len(rows):
                    self._handles.append(
                        self.scene.add_arrows(
                            f"/terrain/{name}",
                            rows,
                            COLORS[color],
                            shaft_radius=0.02,
                            head_radius=0.05,
                            head_length=0.12,
                        )
                    )
            best = start_poses[0]
            self._handles.append(
                self.scene.add_label(
                    "/terrain/best_start", "best start", position=(best["x_m"], best["y_m"], z[0] + 0.3)
                )
            )
