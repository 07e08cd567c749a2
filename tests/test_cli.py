"""The ``hexapod`` command line, run as a user runs it (a subprocess)."""

import json
import subprocess
import sys

import mujoco
import pytest


def _hexapod(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "backend.cli", *args], capture_output=True, text=True, timeout=300, cwd=cwd
    )


def test_cli_scenario_stand_writes_summary(tmp_path):
    result = _hexapod("scenario", "stand", "--duration", "1", "--out", str(tmp_path / "stand"))
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "stand" / "summary.json").read_text())
    for key in (
        "fell",
        "body_height_m",
        "body_height_std_m",
        "max_loop_error_m",
        "foot_force_sum_n",
        "weight_n",
        "sim_rtf",
    ):
        assert key in summary
    assert summary["fell"] is False
    assert summary["duration_s"] == pytest.approx(1.0)
    assert summary["sim_rtf"] > 0.0


def test_cli_model_writes_loadable_mjcf(tmp_path):
    path = tmp_path / "sub" / "hexapod.xml"
    result = _hexapod("model", "--xml", str(path))
    assert result.returncode == 0, result.stderr
    assert mujoco.MjModel.from_xml_path(str(path)).nu == 19


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("scenario", "stand", "--duration", "-1"), "duration must be in"),
        (("scenario", "stand", "--duration", "ten"), "duration must be a number"),
        (("scenario", "stand", "--duration", "nan"), "duration must be in"),
        (("scenario", "dance"), "invalid choice"),
        (("model",), "--xml"),
        ((), "required"),
    ],
)
def test_cli_rejects_bad_arguments(args, message):
    result = _hexapod(*args)
    assert result.returncode == 2
    assert message in result.stderr


def test_cli_reports_unwritable_output(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    result = _hexapod("scenario", "stand", "--duration", "0.1", "--out", str(blocker / "out"))
    assert result.returncode == 1
    assert result.stderr.startswith("hexapod: error:")
    assert "Traceback" not in result.stderr


def test_cli_scenario_walk_writes_summary_csv_and_gait_diagram(tmp_path):
    out = tmp_path / "walk"
    result = _hexapod("scenario", "walk", "--gait", "tripod", "--vx", "0.15", "--duration", "4", "--out", str(out))
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "fell",
        "distance_m",
        "mean_speed_mps",
        "lateral_drift_m",
        "heading_error_rad",
        "duty_factor_measured",
        "max_tracking_error_m",
        "sim_rtf",
    ):
        assert key in summary
    assert summary["distance_m"] > 0.3
    rows = (out / "walk.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,x_m,y_m,z_m") and len(rows) > 300
    assert (out / "gait.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--gait", "gallop"), "unknown gait 'gallop'"),
        (("--vx", "nan"), "expected a finite number"),
        (("--vy", "fast"), "expected a number"),
        (("--switch", "eight"), "a switch is TIME:GAIT"),
        (("--switch=-1:tripod",), "switch time must be >= 0"),
        (("--duration", "0"), "duration must be in"),
    ],
)
def test_cli_walk_rejects_bad_arguments(args, message):
    result = _hexapod("scenario", "walk", *args)
    assert result.returncode == 2
    assert message in result.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("push-recovery", "--forces", "1,2"), "give three forces"),
        (("push-recovery", "--forces", "100,nan,300"), "expected a finite number"),
        (("push-recovery", "--forces", "100,200,9000"), "push forces must be in [0, 5000] N"),
        (("push-limit", "--adapt"), "unrecognized arguments"),
    ],
)
def test_cli_push_scenarios_reject_bad_arguments(args, message):
    result = _hexapod("scenario", *args)
    assert result.returncode == 2
    assert message in result.stderr


def test_cli_push_recovery_writes_summary_and_figure(tmp_path):
    out = tmp_path / "push"
    result = _hexapod("scenario", "push-recovery", "--no-adapt", "--out", str(out))
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert {"fell", "recovered", "pushes"} <= set(summary)
    assert all(
        set(p)
        >= {
            "t_s",
            "force_n",
            "min_margin",
            "min_predicted_margin",
            "foot3_min_force_n",
            "min_feet_in_contact",
            "lead_time_s",
        }
        for p in summary["pushes"]
    )
    assert (out / "push_recovery.png").read_bytes()[:4] == b"\x89PNG"
