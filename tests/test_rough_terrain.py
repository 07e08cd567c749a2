"""Scenario rough-terrain (paper 5.1): 20 mm bricks, blind tripod, with and without compliance (real MuJoCo)."""

import subprocess
import sys

import pytest

from backend.scenarios.common import write_summary
from backend.scenarios.rough import RoughSpec, plot_brick_step, run_rough


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from robot_model import REFERENCE

    on, record = run_rough(REFERENCE, RoughSpec(brick_height_m=0.02, seed=0))
    off, _ = run_rough(REFERENCE, RoughSpec(brick_height_m=0.02, seed=0, compliance=False))
    out = tmp_path_factory.mktemp("rough")
    write_summary(out, on)
    plot_brick_step(record, out / "brick_step.png")
    return on, off, out


def test_rough_terrain_bricks_20mm_walks_3m_level(runs) -> None:
    on, _, out = runs
    assert not on["fell"]
    assert on["distance_m"] >= 3.0
    assert on["max_body_tilt_deg"] < 2.0
    assert on["early_touchdowns"] >= 1
    assert (out / "summary.json").exists() and (out / "brick_step.png").stat().st_size > 10_000


def test_rough_terrain_brick_step_stops_on_the_brick(runs) -> None:
    step = runs[0]["brick_step"]
    assert step is not None
    assert step["actual_end_z_m"] - step["planned_end_z_m"] == pytest.approx(0.02, abs=0.003)
    assert step["settle_time_s"] < step["swing_duration_s"]


def test_rough_terrain_compliance_softens_touch_downs_and_keeps_the_body_level(runs) -> None:
    """Same bricks and seed, compliance off: a 30 % higher peak foot force (issue #5) and a more tilted
    body. The peak is the load a foot holds for 10 ms (seed 0: 833 N off against 622 N on, 1.34x;
    without the stance load limit 674 N, 1.24x). The one-sample peak is a strike, the same either way
    (841 against 819 N): a foot meeting the ground carries 40 kg of screw armature, and for one 2 ms
    sample the contact stops it (docs/performance.md, "Rough terrain")."""
    on, off, _ = runs
    assert off["peak_foot_force_10ms_n"] > 1.3 * on["peak_foot_force_10ms_n"]
    assert off["max_body_tilt_deg"] > 1.3 * on["max_body_tilt_deg"]


def test_rough_terrain_rubble_tripod_walks_3m() -> None:
    """Random rubble 0-60 mm, seed 3: 3 m without a fall in the tripod's own time (27 s; 37 s when the
    footholds were placed at the commanded body pose and the adapter walked quadruped spells). The
    10-seed sweep is in docs/performance.md."""

    from robot_model import REFERENCE

    summary, _ = run_rough(REFERENCE, RoughSpec(brick_height_m=0.06, rubble=True, seed=3))
    assert not summary["fell"]
    assert summary["distance_m"] >= 3.0
    assert summary["duration_s"] < 30.0
    assert summary["max_body_tilt_deg"] < 3.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--brick-height", "-0.02"), "brick height must be in"),
        (("--brick-height", "5"), "brick height must be in"),
        (("--brick-height", "nan"), "finite"),
        (("--seed", "-1"), "seed must be in"),
        (("--seed", "x"), "seed must be a whole number"),
        (("--gait", "hop"), "unknown gait"),
        (("--adapt", "--brick-height", "nan"), "finite"),  # --adapt is known: the height is what is refused
    ],
)
def test_rough_terrain_cli_rejects_bad_arguments(args, message, tmp_path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "backend.cli", "scenario", "rough-terrain", *args, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert message in result.stderr


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"brick_height_m": 0.0}, "brick height"),
        ({"brick_height_m": 0.5}, "beyond"),
        ({"distance_m": -1.0}, "distance"),
    ],
)
def test_rough_terrain_spec_rejects_bad_values(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        RoughSpec(**kwargs)
