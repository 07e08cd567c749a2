"""Shared fixtures: the reference robot and a seeded random generator; the longest test files first, and the
files that drive chromium on one worker."""

from __future__ import annotations

from pathlib import Path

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


# The files that drive chromium run on one xdist worker, one after another: two software-WebGL pages with their
# backends and consoles at once overload two cores, and a starved page misses its 30 s UI waits.
CHROMIUM_FILES = frozenset(
    ("test_console_browser.py", "test_console_login.py", "test_console_operator.py", "test_console_replay.py")
)
CHROMIUM_SCOPE = "tests/(the chromium files)"


def chromium_aware_scope(nodeid: str) -> str:
    """A test's xdist scope under ``--dist loadfile``: its file, or one scope for every CHROMIUM_FILES test."""
    path = nodeid.split("::", 1)[0]
    return CHROMIUM_SCOPE if Path(path).name in CHROMIUM_FILES else path


def pytest_xdist_make_scheduler(config, log):
    """``--dist loadfile`` with CHROMIUM_FILES as one scope; any other mode is xdist's own."""
    if config.getoption("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadScopeScheduling

    class ChromiumAwareScheduling(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return chromium_aware_scope(nodeid)

    return ChromiumAwareScheduling(config, log)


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


def pytest_configure(config) -> None:
    """``RUST_LOG`` set (e.g. ``zenoh=info``): this process's zenoh sessions log too (stderr, shown with a failure)."""
    import zenoh

    zenoh.try_init_log_from_env()
