"""Online mapping: the thin stateful wrapper that fuses LIDAR scans into an elevation map as the robot walks.

Scans arrive at 50 Hz with a few hundred points each; re-deriving the map
(despike, fill) after every scan would cost more than the scan, so points
queue until ``map`` is read or ``max_pending_points`` accumulate, then
:func:`~backend.perception.elevation.fuse_points` folds them in at once. The
published map is always an immutable :class:`ElevationMap`, swapped whole.
"""

from __future__ import annotations

import numpy as np

from backend.perception.elevation import ElevationMap, MapConfig, empty_map, fuse_points
from backend.perception.metrics import MetricsConfig, TerrainMetrics, TerrainSummary, terrain_ahead, terrain_metrics

Array = np.ndarray

DEFAULT_MAX_PENDING_POINTS = 200_000


class TerrainMapper:
    """Fuses world-frame clouds into a map on a fixed grid; ``map`` / ``metrics`` / ``ahead`` read it."""

    def __init__(
        self,
        start: ElevationMap | tuple[float, float, float, float],
        config: MapConfig | None = None,
        metrics_config: MetricsConfig | None = None,
        max_pending_points: int = DEFAULT_MAX_PENDING_POINTS,
    ) -> None:
        self.config = config or MapConfig()
        self.metrics_config = metrics_config or MetricsConfig()
        self.max_pending_points = max_pending_points
        self.reset(start)

    def reset(self, start: ElevationMap | tuple[float, float, float, float]) -> None:
        """Start from a map (its observed cells are kept) or from an all-unknown grid over an extent [m]."""
        if isinstance(start, ElevationMap):
            self._map = start
        else:
            self._map = empty_map(start, self.config.resolution_m)
        self._pending: list[Array] = []
        self._pending_count = 0
        self._metrics: TerrainMetrics | None = None

    def update(self, points_w: Array) -> None:
        """Queue a world-frame cloud (n, 3) [m]; fuses when enough points are waiting."""
        points_w = np.asarray(points_w, dtype=np.float64).reshape(-1, 3)
        if len(points_w) == 0:
            return
        self._pending.append(points_w)
        self._pending_count += len(points_w)
        if self._pending_count >= self.max_pending_points:
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            self._map = fuse_points(self._map, np.concatenate(self._pending), self.config)
            self._pending, self._pending_count, self._metrics = [], 0, None

    @property
    def map(self) -> ElevationMap:
        """The current map, with every queued point fused."""
        self._flush()
        return self._map

    @property
    def metrics(self) -> TerrainMetrics:
        """Metrics of the current map (recomputed only after new points)."""
        current = self.map
        if self._metrics is None or self._metrics.elevation is not current:
            self._metrics = terrain_metrics(current, self.metrics_config)
        return self._metrics

    def ahead(self, pose_xy_yaw: tuple[float, float, float], **region: float) -> TerrainSummary:
        """:func:`~backend.perception.metrics.terrain_ahead` on the current map."""
        return terrain_ahead(self.metrics, pose_xy_yaw, **region)
