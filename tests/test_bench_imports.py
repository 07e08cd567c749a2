"""Every benchmark behind ``make bench`` imports: a name moved elsewhere in the code breaks the suite here, not
the next ``make bench`` (the browser bench once imported the chromium path from a test file that no longer had
it)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


@pytest.mark.parametrize("name", sorted(p.stem for p in BENCH.glob("*.py")))
def test_bench_module_imports(name, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))  # the benches import each other as run from bench/
    module = importlib.import_module(name)
    assert module.__doc__, f"bench/{name}.py has no docstring saying what it measures"
    sys.modules.pop(name, None)
