"""Pushes the 3D view draws while they act: what was sent, matched to the backend's ``push`` event.

The console records each push it sends (force, duration, point on the body) per
operator; when the backend's ``push`` event for that operator arrives (the push
was accepted and starts at the event's ``t_s``), the push becomes active until
``t_s + duration_s`` of simulated time. A push from elsewhere (teleop, another
console) is read from the event's message (``push [fx, fy, fz] N for d s``) and
drawn at the centre of mass. Pure logic; thread-safe ``sent``.
"""

from __future__ import annotations

import re
import threading
from collections import defaultdict, deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from console.geometry import quat_rotate

ARROW_M_PER_N = 0.0015  # as the foot-force arrows
ARROW_MAX_M = 1.2
_MESSAGE = re.compile(r"push \[([^\]]+)\] N for ([0-9.eE+-]+) s")


@dataclass(frozen=True)
class ActivePush:
    force_w_n: tuple[float, float, float]
    point_body_m: tuple[float, float, float] | None  # None: the centre of mass
    start_s: float
    end_s: float  # simulated time

    def arrow(self, body_pos_w_m: Any, body_quat_wxyz: Any, cog_w_m: Any) -> np.ndarray:
        """(1, 2, 3) start and tip of the arrow [m, world]: its tip at the point pushed, pointing along the force."""
        if self.point_body_m is None:
            tip = np.asarray(cog_w_m if cog_w_m is not None else body_pos_w_m, dtype=float)
        else:
            tip = np.asarray(body_pos_w_m, float) + quat_rotate(np.asarray(body_quat_wxyz, float),
                                                                 np.asarray(self.point_body_m, float))  # fmt: skip
        force = np.asarray(self.force_w_n, dtype=float)
        norm = float(np.linalg.norm(force))
        length = min(ARROW_MAX_M, ARROW_M_PER_N * norm)
        direction = force / norm if norm > 0 else np.array([0.0, 0.0, -1.0])
        return np.array([[tip - direction * max(length, 0.05), tip]])


class PushLog:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._sent: dict[str, deque[dict[str, Any]]] = defaultdict(lambda: deque(maxlen=8))
        self.active: ActivePush | None = None

    def sent(self, operator_id: str, fields: dict[str, Any]) -> None:
        """A push command this console sent for ``operator_id`` (its ``force_n``, ``duration_s``, ``point_body_m``)."""
        with self._lock:
            self._sent[operator_id].append(dict(fields))

    def accepted(self, event: dict[str, Any]) -> ActivePush | None:
        """The backend's ``push`` event: the push now acting (also kept as :attr:`active`)."""
        with self._lock:
            queue = self._sent.get(str(event.get("operator")))
            fields = queue.popleft() if queue else None
        t_s = float(event.get("t_s", 0.0))
        if fields is not None:
            force = tuple(float(v) for v in fields["force_n"])
            point = fields.get("point_body_m")
            duration = float(fields["duration_s"])
        else:
            match = _MESSAGE.search(str(event.get("message", "")))
            if match is None:
                return None
            force = tuple(float(v) for v in match.group(1).split(","))
            point, duration = None, float(match.group(2))
        if len(force) != 3:
            return None
        self.active = ActivePush(force, None if point is None else tuple(float(v) for v in point),  # type: ignore[arg-type]
                                 t_s, t_s + duration)  # fmt: skip
        return self.active

    def acting(self, t_s: float) -> ActivePush | None:
        """The push acting at simulated time ``t_s`` (None once it ended, or after a backend restart)."""
        push = self.active
        if push is None:
            return None
        if t_s > push.end_s or t_s < push.start_s - 1.0:  # over, or the clock went back (a restart)
            self.active = None
            return None
        return push if t_s >= push.start_s - 0.05 else None
