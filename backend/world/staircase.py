"""Test world: a staircase of boxes, up to a landing and down the other side (ground truth known).

The robot starts at the origin facing +x. ``steps`` risers of ``rise_m`` at
``run_m`` spacing start at ``first_riser_x_m``; after a ``landing_m`` long top
tread the same steps lead back down to the floor. Each step is one slab box
(``width_m`` wide across y, centred on y = 0): slab k spans the height
[(k - 1) rise, k rise] and the x range between its up and its down riser.

The staircase is refused when the robot could not climb it: a rise beyond
``MAX_RISE_M`` (what the legs reach with the body pitched along the stairs,
measured with the planner's workspace check, see docs/architecture.md), a run
shorter than ``MIN_RUN_M`` (a tread must leave room for the foot between its
edges) or longer than ``MAX_RUN_M``, a landing the six feet do not fit on, no
steps, or values that are not finite numbers. Each error names the limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.control.stairs import StairProfile, StairsConfig
from backend.perception.elevation import ElevationMap
from robot_model.geometry import REFERENCE
from robot_model.rotations import Array

# The highest rise whose whole climb (4 steps up, landing, 4 down at a 0.30 m run) the planner's workspace
# check passes with the stairs gait: 0.13 m with the body at 0.91 m; 0.14 m gets stuck at the first
# steps even at the highest body (0.92 m). Measured with the planner alone (docs/architecture.md).
MAX_RISE_M = 0.13
MIN_RISE_M = 0.01
MIN_RUN_M = 2.0 * StairsConfig().edge_margin_m + 0.06  # a 6 cm safe part between the two edge margins
MAX_RUN_M = 0.6  # the stride limit at nominal height: beyond, a tread is a landing, not a step
MAX_STEPS = 10
FOOT_SPAN_M = 2.0 * float(np.abs(REFERENCE.nominal_feet_in_body[:, 0]).max())  # front to rear feet
MIN_LANDING_M = FOOT_SPAN_M + 2.0 * StairsConfig().edge_margin_m  # all six feet on the top tread
MAP_RESOLUTION_M = 0.02


@dataclass(frozen=True)
class Slab:
    """A static box centred at (x, 0, z) with half sizes [m] (one step of the staircase)."""

    x_m: float
    z_m: float
    half_length_m: float
    half_width_m: float
    half_height_m: float

    def box(self) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
        """(centre (3,), half sizes (3,), yaw) for the MuJoCo model, as a brick gives it."""
        return (self.x_m, 0.0, self.z_m), (self.half_length_m, self.half_width_m, self.half_height_m), 0.0


@dataclass(frozen=True, kw_only=True)
class StaircaseSpec:
    steps: int = 4
    rise_m: float = 0.12
    run_m: float = 0.30
    landing_m: float = 1.5
    first_riser_x_m: float = 0.85
    width_m: float = 2.4
    down: bool = True  # steps back down after the landing

    def __post_init__(self) -> None:
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or not 1 <= self.steps <= MAX_STEPS:
            raise ValueError(f"steps must be an integer in [1, {MAX_STEPS}], got {self.steps!r}")
        for name in ("rise_m", "run_m", "landing_m", "first_riser_x_m", "width_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"stair {name} must be a finite number, got {value!r}")
        if not MIN_RISE_M <= self.rise_m <= MAX_RISE_M:
            raise ValueError(
                f"stair rise {self.rise_m} m is outside [{MIN_RISE_M}, {MAX_RISE_M}] m "
                f"(MAX_RISE_M: what the legs reach with the body pitched along the stairs)"
            )
        if not MIN_RUN_M <= self.run_m <= MAX_RUN_M:
            raise ValueError(
                f"stair run {self.run_m} m is outside [{MIN_RUN_M:.2f}, {MAX_RUN_M}] m "
                f"(MIN_RUN_M: a foot needs room between the tread's edge margins)"
            )
        if self.landing_m < MIN_LANDING_M:
            raise ValueError(f"landing {self.landing_m} m is shorter than {MIN_LANDING_M:.2f} m (six feet on it)")
        if self.first_riser_x_m < FOOT_SPAN_M / 2.0 + StairsConfig().edge_margin_m:
            raise ValueError("the first riser must be ahead of the robot's front feet at the start")
        if self.width_m < 2.0:
            raise ValueError("stairs narrower than 2 m do not fit the robot's feet (1.4 m apart)")

    @property
    def riser_x_m(self) -> tuple[float, ...]:
        up = [self.first_riser_x_m + k * self.run_m for k in range(self.steps)]
        if not self.down:
            return tuple(up)
        top_end = up[-1] + self.landing_m
        return tuple(up + [top_end + k * self.run_m for k in range(self.steps)])

    @property
    def rises_m(self) -> tuple[float, ...]:
        return (self.rise_m,) * self.steps + ((-self.rise_m,) * self.steps if self.down else ())

    @property
    def end_x_m(self) -> float:
        """Where the staircase ends (the last riser; without the way down, the landing's end)."""
        return self.riser_x_m[-1] + (0.0 if self.down else self.landing_m)

    def profile(self) -> StairProfile:
        """Ground truth as a stair profile (heading +x from the origin)."""
        return StairProfile((0.0, 0.0), 0.0, self.riser_x_m, self.rises_m)

    def slabs(self) -> tuple[Slab, ...]:
        """One slab per step, for the simulator (``SimRobot(..., bricks=spec.slabs())``)."""
        out = []
        risers = self.riser_x_m
        for k in range(self.steps):
            x0 = risers[k]
            x1 = risers[len(risers) - 1 - k] if self.down else self.end_x_m
            out.append(
                Slab(0.5 * (x0 + x1), (k + 0.5) * self.rise_m, 0.5 * (x1 - x0), 0.5 * self.width_m, 0.5 * self.rise_m)
            )
        return tuple(out)

    def height_at(self, xy_m: Array) -> Array:
        """Ground truth height at points (..., 2) [m]."""
        xy = np.asarray(xy_m, dtype=float)
        inside = np.abs(xy[..., 1]) <= 0.5 * self.width_m
        return np.where(inside, self.profile().height_m(xy[..., 0]), 0.0)

    def elevation_map(self, margin_m: float = 1.0) -> ElevationMap:
        """The map a survey would give: the true heights on a MAP_RESOLUTION_M grid around the stairs."""
        x0, x1 = -margin_m - FOOT_SPAN_M, self.end_x_m + margin_m + FOOT_SPAN_M
        y0, y1 = -0.5 * self.width_m - margin_m, 0.5 * self.width_m + margin_m
        nx, ny = round((x1 - x0) / MAP_RESOLUTION_M), round((y1 - y0) / MAP_RESOLUTION_M)
        xs = x0 + (np.arange(nx) + 0.5) * MAP_RESOLUTION_M
        ys = y0 + (np.arange(ny) + 0.5) * MAP_RESOLUTION_M
        X, Y = np.meshgrid(xs, ys)
        heights = self.height_at(np.stack([X, Y], axis=-1))
        return ElevationMap((x0, y0), MAP_RESOLUTION_M, heights, np.ones_like(heights, dtype=bool))
