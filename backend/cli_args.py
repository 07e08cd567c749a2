"""Argument types shared by the ``hexapod`` sub-commands: each refuses bad text with a message naming it."""

from __future__ import annotations

import argparse
import math

MAX_SCENARIO_DURATION_S = 3600.0


def duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"duration must be a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and 0.0 < value <= MAX_SCENARIO_DURATION_S):
        raise argparse.ArgumentTypeError(f"duration must be in (0, {MAX_SCENARIO_DURATION_S:.0f}] s, got {text}")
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
