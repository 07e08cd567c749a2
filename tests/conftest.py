"""Shared fixtures: the reference robot and a seeded random generator; the longest test files first."""

from __future__ import annotations

import numpy as np
import pytest

from robot_model import REFERENCE, RobotGeometry

# Test files by their time on two cores, longest first (pytest --durations=0, summed per file). pytest-xdist
# (--dist loadgroup, a group per file) hands the groups to its two workers in collection order, so a long file
# collected last would run alone at the end; these go first, every other file after them in the usual order.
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


# The files that drive chromium run one after another on one worker (pytest-xdist --dist loadgroup): two
# pages under software WebGL at once starve each other on two cores (a page stalled for minutes on CI). Their
# sum stays under half the suite, so the other worker's share keeps the two busy.
CHROMIUM_FILES = ("test_console_browser.py", "test_console_login.py", "test_console_operator.py",
                  "test_console_replay.py")  # fmt: skip


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Order the files as LONGEST_FIRST says (a stable sort: the tests of a file keep their order); one xdist
    group per file, but one for all of CHROMIUM_FILES."""
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group("chromium" if name in CHROMIUM_FILES else name))


@pytest.fixture
def geom() -> RobotGeometry:
    return REFERENCE


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261214)
