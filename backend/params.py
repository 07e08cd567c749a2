"""Tunable parameters: every tunable declares {default, min, max, step, unit}.

A config block is a frozen, keyword-only dataclass whose tunable fields are made
with :func:`tunable`; :func:`validate` checks them once (in ``__post_init__``)
and :func:`bounds_of` lists them, so a console can build its sliders from it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, kw_only=True)
class Bounds:
    """Range and step of a tunable, in its unit."""

    default: float
    min: float
    max: float
    step: float
    unit: str = ""

    def __post_init__(self) -> None:
        if not (self.min <= self.default <= self.max and self.step > 0.0):
            raise ValueError(f"bad bounds {self}: need min <= default <= max and step > 0")


def tunable(default: float, min: float, max: float, step: float, unit: str = "") -> Any:
    """A dataclass field carrying its Bounds in the field metadata."""
    bounds = Bounds(default=default, min=min, max=max, step=step, unit=unit)
    return dataclasses.field(default=default, metadata={"bounds": bounds})


def bounds_of(config_type: type) -> dict[str, Bounds]:
    """Name -> Bounds of every tunable field of a config dataclass."""
    return {f.name: f.metadata["bounds"] for f in dataclasses.fields(config_type) if "bounds" in f.metadata}


def validate(config: object) -> None:
    """Raise ValueError naming the first tunable that is not a finite number inside its bounds."""
    for name, bounds in bounds_of(type(config)).items():
        value = getattr(config, name)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ValueError(f"{type(config).__name__}.{name} must be a finite number, got {value!r}")
        if not bounds.min <= value <= bounds.max:
            raise ValueError(
                f"{type(config).__name__}.{name} = {value} {bounds.unit} is outside [{bounds.min}, {bounds.max}]"
            )
