"""Argument types shared by the ``hexapod`` sub-commands: each refuses bad text with a message naming it."""

from __future__ import annotations

import argparse
import math

from backend.control.command import MAX_SPEED_MPS, MAX_YAW_RATE_RAD_S

MAX_SCENARIO_DURATION_S = 3600.0


def duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"duration must be a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and 0.0 < value <= MAX_SCENARIO_DURATION_S):
        raise argparse.ArgumentTypeError(f"duration must be in (0, {MAX_SCENARIO_DURATION_S:.0f}] s, got {text}")
    return value


def body_speed(text: str) -> float:
    """A body-frame speed [m/s] within the robot's limit (backend.control.command.MAX_SPEED_MPS)."""
    value = finite(text)
    if abs(value) > MAX_SPEED_MPS:
        raise argparse.ArgumentTypeError(f"speed must be within +-{MAX_SPEED_MPS:g} m/s, got {text}")
    return value


def yaw_rate(text: str) -> float:
    """A turn rate [rad/s] within the robot's limit (backend.control.command.MAX_YAW_RATE_RAD_S)."""
    value = finite(text)
    if abs(value) > MAX_YAW_RATE_RAD_S:
        raise argparse.ArgumentTypeError(f"yaw rate must be within +-{MAX_YAW_RATE_RAD_S:g} rad/s, got {text}")
    return value


def finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text}")
    return value


def positive(text: str) -> float:
    value = finite(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def speed(text: str) -> float | None:
    if text.strip().lower() == "max":
        return None
    return positive(text)


def _numbers(text: str, count: int, what: str) -> tuple[float, ...]:
    parts = text.split(",")
    if len(parts) != count:
        raise argparse.ArgumentTypeError(f"{what} needs {count} comma-separated numbers, got {text!r}")
    values = tuple(finite(p.strip()) for p in parts)
    return values


def roi_box(text: str) -> tuple[float, float, float, float]:
    """``X0,X1,Y0,Y1`` [m] with X0 < X1 and Y0 < Y1."""
    x0, x1, y0, y1 = _numbers(text, 4, "ROI X0,X1,Y0,Y1")
    if not (x0 < x1 and y0 < y1):
        raise argparse.ArgumentTypeError(f"ROI needs X0 < X1 and Y0 < Y1, got {text}")
    return x0, x1, y0, y1


def start_pose(text: str) -> tuple[float, float, float]:
    """``X,Y,YAW`` [m, m, rad]."""
    x, y, yaw = _numbers(text, 3, "start X,Y,YAW")
    return x, y, yaw
