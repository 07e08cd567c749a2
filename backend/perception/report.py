"""The ``hexapod terrain FILE`` report: load, map, metrics, stairs -> figures, summary.json, elevation.png."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from backend.perception.cloud import CloudConfig, load_cloud
from backend.perception.elevation import ElevationMap, MapConfig, build_elevation_map
from backend.perception.metrics import TerrainMetrics, summarise, terrain_metrics
from backend.perception.stairs import detect_stairs

DEG = 180.0 / np.pi


def terrain_report(path: Path, resolution_m: float = 0.02) -> tuple[dict, ElevationMap, TerrainMetrics]:
    """Everything ``hexapod terrain`` prints and writes, as a JSON-ready dict, with the map and metrics."""
    t0 = time.perf_counter()
    cloud = load_cloud(path, CloudConfig())
    t1 = time.perf_counter()
    elevation = build_elevation_map(cloud.points_m, MapConfig(resolution_m=resolution_m))
    metrics = terrain_metrics(elevation)
    t2 = time.perf_counter()
    stairs = detect_stairs(elevation)
    lo, hi = cloud.bounds_m
    tilt_deg = float(np.degrees(np.arccos(np.clip(cloud.ground_normal_raw[2], -1.0, 1.0))))
    summary = {
        "file": str(path),
        "units": cloud.units,
        "points_read": cloud.n_read,
        "points": len(cloud.points_m),
        "dropped": cloud.dropped,
        "ground_tilt_levelled_deg": tilt_deg,
        "bounds_min_m": lo.tolist(),
        "bounds_max_m": hi.tolist(),
        "grid": {
            "nx": elevation.shape[1],
            "ny": elevation.shape[0],
            "resolution_m": elevation.resolution_m,
            "origin_xy_m": list(elevation.origin_xy_m),
            "observed_fraction": float(elevation.observed.mean()),
            "unknown_fraction": elevation.unknown_fraction,
            "notes": list(elevation.notes),
        },
        "metrics": summarise(metrics).to_dict(),
        "stairs": None if stairs is None else stairs.to_dict(),
        "timing_s": {"load": t1 - t0, "map_and_metrics": t2 - t1},
    }
    return summary, elevation, metrics


def format_report(summary: dict) -> str:
    """The human-readable lines printed by ``hexapod terrain``."""
    g, m = summary["grid"], summary["metrics"]
    lo, hi = summary["bounds_min_m"], summary["bounds_max_m"]

    def fmt(value, scale=1.0, unit="", digits=3):
        return "n/a" if value is None else f"{value * scale:.{digits}f}{unit}"

    dropped = ", ".join(f"{k} {v:,}" for k, v in summary["dropped"].items() if v) or "none"
    lines = [
        f"{summary['file']}: {summary['points']:,} points ({summary['points_read']:,} read; dropped: {dropped})",
        f"units: {summary['units']}; levelled a {summary['ground_tilt_levelled_deg']:.2f} deg ground tilt",
        f"bounds: x [{lo[0]:.3f}, {hi[0]:.3f}] y [{lo[1]:.3f}, {hi[1]:.3f}] z [{lo[2]:.3f}, {hi[2]:.3f}] m",
        f"grid: {g['nx']} x {g['ny']} cells of {g['resolution_m']:.3g} m; observed {g['observed_fraction']:.1%}, "
        f"unknown {g['unknown_fraction']:.1%}",
        f"slope: max {fmt(m['max_slope_rad'], DEG, ' deg', 1)}, p95 {fmt(m['p95_slope_rad'], DEG, ' deg', 1)}",
        f"step height: max {fmt(m['max_step_m'], unit=' m')}; roughness: mean {fmt(m['mean_roughness_m'], unit=' m')}, "
        f"p95 {fmt(m['p95_roughness_m'], unit=' m')}",
        f"traversability: mean {fmt(m['mean_traversability'], digits=2)}, "
        f"untraversable {fmt(m['untraversable_fraction'], 100, ' %', 1)} of known cells",
    ]
    for note in g["notes"]:
        lines.append(f"note: {note}")
    s = summary["stairs"]
    if s is None:
        lines.append("stairs: none found")
    else:
        lines.append(
            f"stairs: {s['count']} steps, rise {s['rise_m']:.3f} m, run {s['run_m']:.3f} m, "
            f"heading {s['heading_deg']:.0f} deg"
        )
    return "\n".join(lines)


def write_png(path: Path, elevation: ElevationMap, metrics: TerrainMetrics, title: str) -> Path:
    """Elevation (unknown cells grey) and traversability side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x0, x1, y0, y1 = elevation.extent_xy_m
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), constrained_layout=True)
    for ax, data, label, cmap in (
        (axes[0], elevation.heights, "height [m]", "terrain"),
        (axes[1], metrics.traversability, "traversability", "RdYlGn"),
    ):
        ax.set_facecolor("0.6")
        image = ax.imshow(data, origin="lower", extent=(x0, x1, y0, y1), cmap=cmap, interpolation="nearest")
        fig.colorbar(image, ax=ax, label=label, shrink=0.85)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    axes[0].set_title(f"{title}: elevation (grey = unknown)")
    axes[1].set_title("traversability")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def run_terrain_command(path: Path, out_dir: Path, resolution_m: float) -> tuple[str, Path, Path]:
    """Report on ``path`` and write ``out_dir``/summary.json and elevation.png; returns (text, json, png)."""
    summary, elevation, metrics = terrain_report(path, resolution_m)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / "summary.json"
    json_path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    png_path = write_png(out_dir / "elevation.png", elevation, metrics, Path(path).name)
    return format_report(summary), json_path, png_path
