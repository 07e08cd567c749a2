"""Shared fixtures: the reference robot and a seeded random generator; the longest test files first."""

from __future__ import annotations

import numpy as np
import pytest

from robot_model import REFERENCE, RobotGeometry

# Test files by their time on two cores, longest first (pytest --durations=0, summed per file). pytest-xdist
# (--dist loadfile) hands files to its two workers in collection order, so a long file collected last would
# run alone at the end; these go first, every other file after them in the usual order.
LONGEST_FIRST = (
    "test_console_browser.py",
    "test_service_terrain.py",
    "test_rough_terrain.py",
    "test_stairs.py",
    "test_push.py",
    "test_console_login.py",
    "test_real_terrain.py",
    "test_walk.py",
    "test_console_operator.py",
    "test_carry.py",
    "test_replay.py",
    "test_rough_one_by_one.py",
    "test_service_faults.py",
    "test_security.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Order the files as LONGEST_FIRST says (a stable sort: the tests of a file keep their order)."""
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture
def geom() -> RobotGeometry:
    return REFERENCE


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261214)
