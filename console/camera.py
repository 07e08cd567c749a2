"""Camera-follow: each tab whose Follow is on has its camera moved with the robot's body, keeping the view the
operator chose (the camera is shifted by the body's motion, never re-aimed)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np


class CameraFollow:
    """The body position each following tab's camera last moved with, by viser client id."""

    def __init__(self) -> None:
        self._from: dict[int, np.ndarray] = {}

    def update(self, panels: Mapping[int, Any], body_pos_m: Any) -> None:
        """Shift the camera of every panel with ``follow`` on by the body's motion since the last update."""
        body = np.asarray(body_pos_m, dtype=float)
        for client_id, panel in panels.items():
            if not panel.follow:
                self._from.pop(client_id, None)
                continue
            previous = self._from.get(client_id)
            self._from[client_id] = body
            if previous is None:
                continue
            try:
                camera = panel.client.camera
                camera.position = camera.position + (body - previous)
            except AssertionError:
                pass  # the browser has not reported its camera yet
