from dataclasses import dataclass

import pytest

from backend.params import Bounds, bounds_of, tunable, validate


@dataclass(frozen=True, kw_only=True)
class _Demo:
    gain: float = tunable(2.0, 0.0, 10.0, 0.5, "N/m")
    label: str = "not tunable"

    def __post_init__(self) -> None:
        validate(self)


def test_params_bounds_listed_and_defaults_applied():
    assert _Demo().gain == 2.0
    assert bounds_of(_Demo) == {"gain": Bounds(default=2.0, min=0.0, max=10.0, step=0.5, unit="N/m")}


def test_params_validate_names_field_and_range():
    with pytest.raises(ValueError, match=r"_Demo.gain = 11 N/m is outside \[0.0, 10.0\]"):
        _Demo(gain=11)


def test_params_bad_bounds_rejected():
    with pytest.raises(ValueError, match="bad bounds"):
        Bounds(default=5.0, min=0.0, max=1.0, step=0.1)
    with pytest.raises(ValueError, match="bad bounds"):
        Bounds(default=0.5, min=0.0, max=1.0, step=0.0)
