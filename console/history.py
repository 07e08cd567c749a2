"""Rolling history of the stability signals, shaped for the console's plots (pure numpy)."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

WINDOW_S = 15.0
CAPACITY = 2048  # > WINDOW_S at a 50 Hz state rate, with room for 100 Hz
PLOT_POINTS = 400  # at most this many samples per plotted series: about a chart's width in pixels
SWING_OFFSET = 0.6  # a leg's timeline row steps up this much while it swings


class StabilityHistory:
    """Appended from every state message (Zenoh thread), read by the loop (thread-safe)."""

    def __init__(self, window_s: float = WINDOW_S, capacity: int = CAPACITY, max_points: int = PLOT_POINTS) -> None:
        self.window_s = window_s
        self.max_points = max_points
        self._lock = threading.Lock()
        self._t = np.full(capacity, np.nan)
        self._margin = np.full((capacity, 2), np.nan)  # measured, predicted
        self._force = np.full((capacity, 6), np.nan)  # vertical foot force [N]
        self._swing = np.zeros((capacity, 6), dtype=bool)
        self._n = 0
        self._capacity = capacity

    def __len__(self) -> int:
        return min(self._n, self._capacity)

    def clear(self) -> None:
        with self._lock:
            self._n = 0

    def append(self, state: dict[str, Any]) -> None:
        legs = state["legs"]
        s = state["stability"]
        with self._lock:
            if self._n and state["t_s"] < self._t[(self._n - 1) % self._capacity]:
                self._n = 0  # time went back: a backend restart
            i = self._n % self._capacity
            self._t[i] = state["t_s"]
            self._margin[i] = (s["margin"], s["margin_predicted"])
            self._force[i] = [leg["force_n"][2] for leg in legs]
            self._swing[i] = [leg["phase"] == "swing" for leg in legs]
            self._n += 1

    def _window(self) -> np.ndarray:
        """Indices of the samples inside the window, oldest first, thinned to at most ``max_points``: every
        k-th sample by its running count, so a kept sample stays kept while it is in the window (the chart
        does not shimmer from one redraw to the next)."""
        n = len(self)
        first = self._n - n  # the running count of the oldest stored sample
        order = (np.arange(n) + first) % self._capacity
        if not n:
            return order
        t = self._t[order]
        inside = np.flatnonzero(t >= t[-1] - self.window_s)
        stride = -(-len(inside) // self.max_points)
        kept = inside[(inside + first) % stride == 0]
        if kept[-1] != inside[-1]:
            kept = np.append(kept, inside[-1])  # the newest sample is always drawn
        return order[kept]

    def min_margin(self, window_s: float) -> float | None:
        """The lowest measured margin of the last ``window_s`` of simulated time, or None with no samples."""
        with self._lock:
            n = len(self)
            if n == 0:
                return None
            order = (np.arange(n) + (self._n - n)) % self._capacity
            t, m = self._t[order], self._margin[order, 0]
            recent = m[t >= t[-1] - window_s]
        return float(np.nanmin(recent)) if np.isfinite(recent).any() else None

    def margins(self, threshold: float) -> tuple[np.ndarray, ...]:
        """(t, measured, predicted, threshold) for a uPlot chart."""
        with self._lock:
            idx = self._window()
            t, m = self._t[idx].copy(), self._margin[idx].copy()
        return t, m[:, 0], m[:, 1], np.full(len(t), threshold)

    def foot_forces(self) -> tuple[np.ndarray, ...]:
        """(t, Fz leg 1, ..., Fz leg 6)."""
        with self._lock:
            idx = self._window()
            t, f = self._t[idx].copy(), self._force[idx].copy()
        return (t, *f.T)

    def gait_timeline(self) -> tuple[np.ndarray, ...]:
        """(t, row of leg 1, ..., leg 6): leg k sits at 7 - k, stepped up by SWING_OFFSET while it swings."""
        with self._lock:
            idx = self._window()
            t, swing = self._t[idx].copy(), self._swing[idx].copy()
        rows = (6 - np.arange(6))[None, :] + SWING_OFFSET * swing
        return (t, *rows.T.astype(float))
