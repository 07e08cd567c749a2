"""Test terrain: bricks (static boxes) scattered on the floor, seeded.

A brick is a box standing on the floor (z = 0) with its footprint centred at
(x, y), turned by ``yaw`` about z. :func:`scatter_bricks` draws a field of them
from a seed: all of one chosen height, or random heights (rubble). The
simulator adds them to the MuJoCo world; the controller never sees them (blind
walking): only :func:`ground_height_m` (ground truth) tells what is where.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_model.rotations import Array

MAX_BRICK_HEIGHT_M = 0.2  # beyond any step the legs can take (reach up ~0.175 m)
MAX_BRICKS = 1000
MIN_RUBBLE_HEIGHT_M = 0.002  # a drawn height of zero is a 2 mm slab, not a degenerate box


@dataclass(frozen=True)
class Brick:
    """A box on the floor: footprint centre (x, y) [m], yaw [rad], length x width x height [m]."""

    x_m: float
    y_m: float
    yaw_rad: float
    length_m: float
    width_m: float
    height_m: float

    def __post_init__(self) -> None:
        values = (self.x_m, self.y_m, self.yaw_rad, self.length_m, self.width_m, self.height_m)
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
            raise ValueError(f"brick values must be finite numbers, got {self!r}")
        if not (0.0 < self.height_m <= MAX_BRICK_HEIGHT_M):
            raise ValueError(f"brick height must be in (0, {MAX_BRICK_HEIGHT_M}] m, got {self.height_m}")
        if not (0.0 < self.length_m <= 2.0 and 0.0 < self.width_m <= 2.0):
            raise ValueError(f"brick length and width must be in (0, 2] m, got {self.length_m}, {self.width_m}")

    def box(self) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
        """(centre (3,), half sizes (3,), yaw) for the MuJoCo model."""
        half = (0.5 * self.length_m, 0.5 * self.width_m, 0.5 * self.height_m)
        return (self.x_m, self.y_m, 0.5 * self.height_m), half, self.yaw_rad

    def covers(self, xy: Array) -> bool:
        """Whether the point (x, y) lies over the brick's top face."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        dx, dy = float(xy[0]) - self.x_m, float(xy[1]) - self.y_m
        along, across = c * dx + s * dy, -s * dx + c * dy
        return abs(along) <= 0.5 * self.length_m and abs(across) <= 0.5 * self.width_m


@dataclass(frozen=True, kw_only=True)
class BrickField:
    """How to scatter bricks: ``count`` of them in a strip ahead of the robot (which starts at the origin
    facing +x), footprints ``size_m`` (or random sizes between ``min_size_m`` and ``size_m`` for rubble),
    all ``height_m`` high, or random heights in [0, height_m] (rubble)."""

    height_m: float = 0.02
    rubble: bool = False
    count: int = 24
    seed: int = 0
    x_range_m: tuple[float, float] = (0.75, 4.4)
    y_range_m: tuple[float, float] = (-0.95, 0.95)
    size_m: tuple[float, float] = (0.24, 0.12)  # a brick's length and width
    min_size_m: tuple[float, float] = (0.10, 0.08)

    def __post_init__(self) -> None:
        if isinstance(self.height_m, bool) or not isinstance(self.height_m, int | float):
            raise ValueError(f"brick height must be a number of metres, got {self.height_m!r}")
        if not (math.isfinite(self.height_m) and 0.0 < self.height_m <= MAX_BRICK_HEIGHT_M):
            raise ValueError(f"brick height must be in (0, {MAX_BRICK_HEIGHT_M}] m, got {self.height_m}")
        if isinstance(self.count, bool) or not isinstance(self.count, int) or not 0 <= self.count <= MAX_BRICKS:
            raise ValueError(f"brick count must be an integer in [0, {MAX_BRICKS}], got {self.count!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        for name in ("x_range_m", "y_range_m"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"{name} must be a finite (low, high) pair with low < high, got {(lo, hi)}")


def scatter_bricks(spec: BrickField) -> tuple[Brick, ...]:
    """Draw the bricks of a field (the same seed gives the same bricks)."""
    rng = np.random.default_rng(spec.seed)
    bricks = []
    for _ in range(spec.count):
        x = rng.uniform(*spec.x_range_m)
        y = rng.uniform(*spec.y_range_m)
        yaw = rng.uniform(-math.pi, math.pi)
        if spec.rubble:
            length = rng.uniform(spec.min_size_m[0], spec.size_m[0])
            width = rng.uniform(spec.min_size_m[1], spec.size_m[1])
            height = max(rng.uniform(0.0, spec.height_m), MIN_RUBBLE_HEIGHT_M)
        else:
            (length, width), height = spec.size_m, spec.height_m
        bricks.append(Brick(float(x), float(y), float(yaw), float(length), float(width), float(height)))
    return tuple(bricks)


def ground_height_m(bricks: tuple[Brick, ...], xy: Array) -> float:
    """Ground truth: the top of the highest brick over (x, y), or 0 (the floor)."""
    return max((b.height_m for b in bricks if b.covers(xy)), default=0.0)
