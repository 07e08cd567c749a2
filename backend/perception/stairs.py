"""Stair detection from an elevation map: count, rise and run.

Along a heading, the map is reduced to a height profile: the median height
of the known cells in a band of ``band_width_m`` around a line through
``centre_xy``, one bin per cell length. The profile is cut into flat treads
(runs of bins whose height stays within ``flat_tolerance_m`` of the tread's
median, at least ``min_tread_m`` long); consecutive treads separated by at
most ``max_riser_depth_m`` form a riser of height ``h_next - h_prev``. A
staircase is the longest chain of risers that all go the same way with a rise
in [min_rise_m, max_rise_m] within ``consistency`` of the chain's median, and
inner treads (between two risers of the chain) within ``consistency`` of
their median run. ``run`` is the median riser-to-riser distance.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from backend.params import tunable, validate
from backend.perception.elevation import ElevationMap

Array = np.ndarray


@dataclass(frozen=True, kw_only=True)
class StairConfig:
    band_width_m: float = tunable(0.6, 0.1, 3.0, 0.05, "m")
    flat_tolerance_m: float = tunable(0.02, 0.005, 0.1, 0.005, "m")
    min_tread_m: float = tunable(0.12, 0.04, 1.0, 0.02, "m")
    max_riser_depth_m: float = tunable(0.10, 0.0, 0.5, 0.01, "m")
    min_rise_m: float = tunable(0.05, 0.01, 0.3, 0.01, "m")
    max_rise_m: float = tunable(0.30, 0.05, 0.6, 0.01, "m")
    max_run_m: float = tunable(0.60, 0.1, 2.0, 0.05, "m")
    consistency: float = tunable(0.3, 0.05, 1.0, 0.05, "")
    min_steps: float = tunable(3, 2, 10, 1, "steps")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class Stairs:
    """A detected staircase. ``rise_m`` > 0 going up along ``heading_rad``; riser positions along the line [m]."""

    count: int
    rise_m: float
    run_m: float
    heading_rad: float
    riser_positions_m: tuple[float, ...]
    first_riser_xy_m: tuple[float, float]

    def to_dict(self) -> dict:
        return {
            "count": self.count,
            "rise_m": self.rise_m,
            "run_m": self.run_m,
            "heading_deg": float(np.rad2deg(self.heading_rad)),
            "first_riser_xy_m": list(self.first_riser_xy_m),
        }


def height_profile(
    elevation: ElevationMap, centre_xy: tuple[float, float], heading_rad: float, band_width_m: float
) -> tuple[Array, Array]:
    """Along-line positions s (k,) [m] and median heights (k,) [m] (NaN where no known cell) in the band."""
    xs, ys = elevation.cell_centres()
    X, Y = np.meshgrid(xs - centre_xy[0], ys - centre_xy[1])
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    along, across = c * X + s * Y, -s * X + c * Y
    sel = (np.abs(across) <= band_width_m / 2.0) & elevation.known
    res = elevation.resolution_m
    if not sel.any():
        return np.zeros(0), np.zeros(0)
    bins = np.floor(along[sel] / res).astype(np.int64)
    lo = bins.min()
    bins -= lo
    heights = elevation.heights[sel]
    order = np.lexsort((heights, bins))
    bins, heights = bins[order], heights[order]
    starts = np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])
    counts = np.diff(np.r_[starts, len(bins)])
    medians = heights[starts + (counts - 1) // 2]
    profile = np.full(bins.max() + 1, np.nan)
    profile[bins[starts]] = medians
    return (np.arange(len(profile)) + lo + 0.5) * res, profile


def treads(s: Array, h: Array, config: StairConfig) -> list[tuple[float, float, float]]:
    """Flat segments (s_start, s_end, height) of a profile, in order."""
    out = []
    k, n = 0, len(h)
    while k < n:
        if not np.isfinite(h[k]):
            k += 1
            continue
        end, values = k + 1, [h[k]]
        while end < n and np.isfinite(h[end]) and abs(h[end] - np.median(values)) <= config.flat_tolerance_m:
            values.append(h[end])
            end += 1
        if s[end - 1] - s[k] + (s[1] - s[0] if n > 1 else 0.0) >= config.min_tread_m:
            out.append((float(s[k]), float(s[end - 1]), float(np.median(values))))
        k = end
    return out


def _chains(flat: list[tuple[float, float, float]], config: StairConfig) -> list[list[tuple[float, float]]]:
    """Chains of risers (position, rise) between consecutive treads that are close and of one sign."""
    chains: list[list[tuple[float, float]]] = []
    current: list[tuple[float, float]] = []
    for (_, end0, h0), (start1, _, h1) in itertools.pairwise(flat):
        rise = h1 - h0
        ok = start1 - end0 <= config.max_riser_depth_m + 1e-9 and config.min_rise_m <= abs(rise) <= config.max_rise_m
        if ok and current and np.sign(rise) != np.sign(current[-1][1]):
            chains.append(current)
            current = []
        if ok:
            current.append(((end0 + start1) / 2.0, rise))
        elif current:
            chains.append(current)
            current = []
    if current:
        chains.append(current)
    return chains


def _consistent(chain: list[tuple[float, float]], config: StairConfig) -> list[tuple[float, float]]:
    """The longest run of the chain whose rises and runs agree within ``consistency``."""
    best: list[tuple[float, float]] = []
    for i in range(len(chain)):
        for j in range(len(chain), i + len(best), -1):
            part = chain[i:j]
            rises = np.abs([r for _, r in part])
            runs = np.diff([p for p, _ in part])
            if np.any(np.abs(rises - np.median(rises)) > config.consistency * np.median(rises)):
                continue
            if len(runs) and (
                np.any(runs > config.max_run_m)
                or np.any(np.abs(runs - np.median(runs)) > config.consistency * np.median(runs))
            ):
                continue
            best = part
            break
    return best


def detect_stairs(
    elevation: ElevationMap,
    *,
    heading_rad: float | None = None,
    centre_xy: tuple[float, float] | None = None,
    config: StairConfig | None = None,
) -> Stairs | None:
    """The staircase with the most steps along ``heading_rad`` (default: the best of 8 headings), or None.

    Ties between headings go to the shortest run (the heading square to the
    risers) and then to stairs going up.
    """
    config = config or StairConfig()
    if centre_xy is None:
        x0, x1, y0, y1 = elevation.extent_xy_m
        centre_xy = ((x0 + x1) / 2.0, (y0 + y1) / 2.0)
    headings = [heading_rad] if heading_rad is not None else [k * np.pi / 4.0 for k in range(8)]
    best: tuple | None = None
    for heading in headings:
        s, h = height_profile(elevation, centre_xy, heading, config.band_width_m)
        if len(s) < 3:
            continue
        for chain in _chains(treads(s, h, config), config):
            part = _consistent(chain, config)
            if len(part) < config.min_steps:
                continue
            positions = [p for p, _ in part]
            rise = float(np.median([r for _, r in part]))
            run = float(np.median(np.diff(positions)))
            key = (len(part), -round(run, 3), rise > 0)  # runs equal to 1 mm tie (float noise)
            if best is None or key > best[0]:
                c, sn = np.cos(heading), np.sin(heading)
                first = (centre_xy[0] + c * positions[0], centre_xy[1] + sn * positions[0])
                best = (key, Stairs(len(part), rise, run, float(heading), tuple(positions), first))
    return None if best is None else best[1]
