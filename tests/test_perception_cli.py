"""``hexapod terrain`` run as a user runs it (a subprocess)."""

import json
import subprocess
import sys
from pathlib import Path

TERRAIN_DIR = Path(__file__).resolve().parents[1] / "static" / "terrains"


def _hexapod(*args):
    return subprocess.run([sys.executable, "-m", "backend.cli", *args], capture_output=True, text=True, timeout=300)


def test_cli_terrain_reports_a_bundled_sample(tmp_path):
    out = tmp_path / "stairs"
    result = _hexapod("terrain", str(TERRAIN_DIR / "stairs.ply"), "--resolution", "0.02", "--out", str(out))
    assert result.returncode == 0, result.stderr
    for words in (
        "points",
        "cloud: x [",
        "start poses: ",
        "grid: 20",
        "slope: max",
        "step height: max",
        "roughness",
        "stairs: 4 steps",
    ):
        assert words in result.stdout, result.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stairs"]["count"] == 4
    assert abs(summary["stairs"]["rise_m"] - 0.12) < 0.01 and abs(summary["stairs"]["run_m"] - 0.30) < 0.03
    assert summary["grid"]["resolution_m"] == 0.02 and summary["points"] > 100_000
    for key in ("max_step_m", "max_slope_rad", "p95_roughness_m", "mean_traversability", "unknown_fraction"):
        assert key in summary["metrics"]
    assert (out / "elevation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_terrain_refuses_a_bad_file(tmp_path):
    bad = tmp_path / "broken.pcd"
    bad.write_bytes(
        b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 9\nHEIGHT 1\nPOINTS 9\nDATA binary\n"
    )
    result = _hexapod("terrain", str(bad), "--out", str(tmp_path / "out"))
    assert result.returncode == 1
    assert "hexapod: error:" in result.stderr and "broken.pcd" in result.stderr and "truncated" in result.stderr
    assert not (tmp_path / "out" / "summary.json").exists()
    missing = _hexapod("terrain", str(tmp_path / "nope.las"))
    assert missing.returncode == 1 and "nope.las" in missing.stderr
    unknown = tmp_path / "cloud.e57"
    unknown.write_bytes(b"x")
    result = _hexapod("terrain", str(unknown))
    assert result.returncode == 1 and "unknown extension" in result.stderr


def test_cli_terrain_rejects_a_bad_resolution():
    result = _hexapod("terrain", "x.ply", "--resolution", "-1")
    assert result.returncode == 2 and "positive" in result.stderr
