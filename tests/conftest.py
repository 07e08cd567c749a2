"""Shared fixtures: the reference robot and a seeded random generator."""

from __future__ import annotations

import numpy as np
import pytest

from robot_model import REFERENCE, RobotGeometry


@pytest.fixture
def geom() -> RobotGeometry:
    return REFERENCE


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261214)
