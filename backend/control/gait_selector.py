"""Rolling gait selection (the ``auto`` gait): the gait from the terrain ahead and the predicted margin.

Gaits are ranked by stability: tripod (3+3, duty 1/2), quadruped (4+2, 2/3),
one-by-one (5+1, 5/6). The terrain ahead (a :class:`TerrainSummary` of the
map, :func:`backend.perception.terrain_ahead`) asks for a rank: each figure
(95th percentiles of step height, slope and roughness: a scanned cloud's odd
noise spike must not decide) above a gait's limit moves
to the next one; ground mostly unknown ahead asks for at least the quadruped.
A predicted stability margin below ``margin_low`` asks for one rank more than
the current gait (the paper's rolling planning: a gait change when the margin
is predicted to fall).

Hysteresis, so the gait does not flicker: going back to a less stable gait
needs every figure below ``(1 - hysteresis)`` of its limit and the margin
above ``margin_low + margin_hysteresis``, and at least ``dwell_s`` since the
last change; a more stable gait is taken at once. Every change comes with its
reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from backend.control.gaits import Gait
from backend.params import tunable, validate
from backend.perception.metrics import TerrainSummary

RANKED = (Gait.TRIPOD, Gait.QUADRUPED, Gait.ONE_BY_ONE)


@dataclass(frozen=True, kw_only=True)
class SelectorConfig:
    """Limits of the tripod and the quadruped (beyond the quadruped's: one-by-one), and the hysteresis."""

    # step height is the max - min over a window of a scanned map: 12 mm of LIDAR noise alone reads ~45 mm
    tripod_max_step_m: float = tunable(0.06, 0.01, 0.15, 0.005, "m")
    quadruped_max_step_m: float = tunable(0.12, 0.02, 0.2, 0.005, "m")
    tripod_max_slope_deg: float = tunable(10.0, 2.0, 30.0, 1.0, "deg")
    quadruped_max_slope_deg: float = tunable(18.0, 5.0, 35.0, 1.0, "deg")
    tripod_max_roughness_m: float = tunable(0.012, 0.002, 0.05, 0.001, "m")
    quadruped_max_roughness_m: float = tunable(0.025, 0.005, 0.08, 0.001, "m")
    unknown_caution: float = tunable(0.5, 0.1, 1.0, 0.05)  # unknown fraction ahead that asks for caution
    margin_low: float = tunable(0.35, 0.1, 0.8, 0.05)
    margin_hysteresis: float = tunable(0.15, 0.0, 0.5, 0.05)
    hysteresis: float = tunable(0.25, 0.0, 0.6, 0.05)
    dwell_s: float = tunable(3.0, 0.0, 20.0, 0.5, "s")

    def __post_init__(self) -> None:
        validate(self)
        for a, b in (("tripod_max_step_m", "quadruped_max_step_m"), ("tripod_max_slope_deg", "quadruped_max_slope_deg"),
                     ("tripod_max_roughness_m", "quadruped_max_roughness_m")):  # fmt: skip
            if getattr(self, a) > getattr(self, b):
                raise ValueError(f"{a} must not exceed {b}")


def terrain_rank(summary: TerrainSummary, config: SelectorConfig, relax: float = 1.0) -> tuple[int, str]:
    """The rank (0 tripod, 1 quadruped, 2 one-by-one) the terrain asks for, and why; limits scaled by ``relax``."""
    figures = [
        ("step", summary.p95_step_m, config.tripod_max_step_m, config.quadruped_max_step_m, "m"),
        ("slope", math.degrees(summary.p95_slope_rad) if math.isfinite(summary.p95_slope_rad) else math.nan,
         config.tripod_max_slope_deg, config.quadruped_max_slope_deg, "deg"),
        ("roughness", summary.p95_roughness_m, config.tripod_max_roughness_m, config.quadruped_max_roughness_m, "m"),
    ]  # fmt: skip
    rank, reasons = 0, []
    for name, value, tripod_max, quadruped_max, unit in figures:
        if not math.isfinite(value):
            continue
        need = 2 if value > quadruped_max * relax else 1 if value > tripod_max * relax else 0
        if need:
            limit = (quadruped_max if need == 2 else tripod_max) * relax
            reasons.append(f"{name} {value:.3g} {unit} > {limit:.3g}")
        rank = max(rank, need)
    if summary.unknown_fraction >= config.unknown_caution and rank < 1:
        rank = 1
        reasons.append(f"{summary.unknown_fraction:.0%} of the ground ahead unknown")
    return rank, ", ".join(reasons) or "easy ground ahead"


class GaitSelector:
    """Thin stateful block: ``update`` at each step boundary (or any rate) gives the gait to walk."""

    def __init__(self, config: SelectorConfig | None = None, start: Gait = Gait.TRIPOD) -> None:
        self.config = config or SelectorConfig()
        self.reset(start)

    def reset(self, start: Gait = Gait.TRIPOD, time_s: float = -math.inf) -> None:
        self.gait = start
        self._changed_s = time_s

    def update(self, time_s: float, ahead: TerrainSummary | None, margin_predicted: float) -> tuple[Gait, str | None]:
        """The gait now, and the reason when it changed (None otherwise)."""
        cfg, current = self.config, RANKED.index(self.gait)
        rank, reason = (0, "no map") if ahead is None else terrain_rank(ahead, cfg)
        if margin_predicted < cfg.margin_low:
            if current + 1 > rank:
                rank, reason = (
                    min(current + 1, len(RANKED) - 1),
                    f"predicted margin {margin_predicted:.2f} < {cfg.margin_low}",
                )
        if rank > current:
            return self._change(time_s, rank, reason)
        if rank < current and time_s - self._changed_s >= cfg.dwell_s:
            relaxed = (0, "no map") if ahead is None else terrain_rank(ahead, cfg, 1.0 - cfg.hysteresis)
            steady = margin_predicted >= cfg.margin_low + cfg.margin_hysteresis
            target = max(relaxed[0], rank)
            if steady and target < current:
                return self._change(time_s, current - 1, f"{relaxed[1]}, margin {margin_predicted:.2f}")
        return self.gait, None

    def _change(self, time_s: float, rank: int, reason: str) -> tuple[Gait, str]:
        previous, self.gait, self._changed_s = self.gait, RANKED[rank], time_s
        return self.gait, f"auto: {previous.value} -> {self.gait.value}: {reason}"
