"""The ``hexapod terrain FILE`` report: the world a cloud becomes (:mod:`backend.loading.pipeline`), metrics,
stairs, start poses -> figures, summary.json, elevation.png."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from backend.perception.cloud import read_file
from backend.perception.elevation import ElevationMap
from backend.perception.metrics import TerrainMetrics, summarise
from backend.perception.stairs import detect_stairs

DEG = 180.0 / np.pi


def terrain_report(
    path: Path, resolution_m: float | None = None, roi_m: tuple[float, float, float, float] | None = None
) -> tuple[dict, ElevationMap | None, TerrainMetrics | None]:
    """Everything ``hexapod terrain`` prints and writes, as a JSON-ready dict, with the map and metrics
    (None when the ROI gave no map). TerrainError when the file is unusable."""
    from backend.loading.pipeline import WorldRequest, load_world, world_summary

    path = Path(path)
    data = read_file(path)
    world = load_world(data, str(path), WorldRequest(roi_m=roi_m, resolution_m=resolution_m))
    summary = world_summary(world)
    if world.metrics is None:
        return summary, None, None
    summary["metrics"] = summarise(world.metrics).to_dict()
    stairs = detect_stairs(world.metrics.elevation)
    summary["stairs"] = None if stairs is None else stairs.to_dict()
    return summary, world.metrics.elevation, world.metrics


def format_report(summary: dict) -> str:
    """The human-readable lines printed by ``hexapod terrain``."""
    lo, hi = summary["overview"]["bounds_min_m"], summary["overview"]["bounds_max_m"]

    def fmt(value, scale=1.0, unit="", digits=3):
        return "n/a" if value is None else f"{value * scale:.{digits}f}{unit}"

    dropped = ", ".join(f"{k} {v:,}" for k, v in summary["dropped"].items() if v) or "none"
    roi = summary["roi_m"]
    lines = [
        f"{summary['file']}: {summary['points']:,} points ({summary['points_read']:,} read; dropped: {dropped})",
        f"cloud: x [{lo[0]:.3f}, {hi[0]:.3f}] y [{lo[1]:.3f}, {hi[1]:.3f}] z [{lo[2]:.3f}, {hi[2]:.3f}] m",
        f"ROI ({'chosen' if summary['roi_chosen'] else 'given'}): x [{roi[0]:.2f}, {roi[1]:.2f}] "
        f"y [{roi[2]:.2f}, {roi[3]:.2f}] m, {summary['points_used']:,} points"
        + ("" if summary["point_spacing_m"] is None else f" {summary['point_spacing_m']:.3g} m apart"),
    ]
    lines += [f"note: {note}" for note in summary["notes"]]
    g = summary.get("grid")
    if g is not None:
        m = summary["metrics"]
        lines += [
            f"grid: {g['nx']} x {g['ny']} cells of {g['resolution_m']:.3g} m; observed {g['observed_fraction']:.1%}, "
            f"interpolated {summary['interpolated_fraction']:.1%} of known, unknown {g['unknown_fraction']:.1%}",
            f"slope: max {fmt(m['max_slope_rad'], DEG, ' deg', 1)}, p95 {fmt(m['p95_slope_rad'], DEG, ' deg', 1)}",
            f"step height: max {fmt(m['max_step_m'], unit=' m')}; roughness: mean "
            f"{fmt(m['mean_roughness_m'], unit=' m')}, p95 {fmt(m['p95_roughness_m'], unit=' m')}",
            f"traversability: mean {fmt(m['mean_traversability'], digits=2)}, "
            f"untraversable {fmt(m['untraversable_fraction'], 100, ' %', 1)} of known cells",
        ]
        lines += [f"note: {note}" for note in g["notes"]]
        s = summary["stairs"]
        lines.append(
            "stairs: none found"
            if s is None
            else f"stairs: {s['count']} steps, rise {s['rise_m']:.3f} m, run {s['run_m']:.3f} m, "
            f"heading {s['heading_deg']:.0f} deg"
        )
    poses = summary["start_poses"]
    if poses:
        best = poses[0]
        lines.append(
            f"start poses: {len(poses)}; best x {best['x_m']:.2f} m, y {best['y_m']:.2f} m, "
            f"yaw {best['yaw_rad'] * DEG:.0f} deg (score {best['score']:.2f})"
        )
    else:
        lines.append(summary["no_start_reason"])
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


def write_overview_png(path: Path, summary: dict, title: str) -> Path:
    """The bounds and ROI box, when there is no map to draw."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo, hi = summary["overview"]["bounds_min_m"], summary["overview"]["bounds_max_m"]
    x0, x1, y0, y1 = summary["roi_m"]
    fig, ax = plt.subplots(figsize=(6, 5), constrained_layout=True)
    ax.add_patch(plt.Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False, label="cloud"))
    ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, color="red", label="ROI"))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.legend()
    ax.set_title(f"{title}: {summary['no_start_reason']}"[:90], fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def run_terrain_command(
    path: Path, out_dir: Path, resolution_m: float | None = None, roi_m: tuple[float, float, float, float] | None = None
) -> tuple[str, Path, Path]:
    """Report on ``path`` and write ``out_dir``/summary.json and elevation.png; returns (text, json, png)."""
    summary, elevation, metrics = terrain_report(path, resolution_m, roi_m)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / "summary.json"
    json_path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    if elevation is None or metrics is None:
        png_path = write_overview_png(out_dir / "elevation.png", summary, Path(path).name)
    else:
        png_path = write_png(out_dir / "elevation.png", elevation, metrics, Path(path).name)
    return format_report(summary), json_path, png_path
