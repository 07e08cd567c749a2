"""Behind ``make crossings``: every bundled terrain walked in ``auto`` from its documented start and from
4 cm to either side; writes bench/crossings.json and prints a markdown table.

Not in ``make test`` (about 4 minutes of its 15). These walks are chaotic (a start
2 cm to the side changes which brick a foot meets), so one run per terrain says little: this runs each
terrain from several starts, two walks at a time, about 10 minutes on two cores.

    python bench/crossings.py [--dy -0.04 0 0.04] [--terrain bricks.laz ...] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TERRAINS = ROOT / "static" / "terrains"
BUNDLED = ("gap.pcd", "stairs.ply", "ramp.laz", "rubble.pcd", "bricks.laz")


def _walk(job: tuple[str, float]) -> dict:
    from backend.scenarios.terrain_walk import TerrainWalkSpec, run_terrain_walk
    from robot_model import REFERENCE

    terrain, dy = job
    summary = run_terrain_walk(REFERENCE, TerrainWalkSpec(terrain=TERRAINS / terrain, start_dy_m=dy))
    keys = ("terrain", "fell", "distance_m", "target_distance_m", "reached_far_edge", "duration_s", "sim_rtf")
    gaits = sorted({c["to"] for c in summary["gait_changes"]})
    return {"start_dy_m": dy, **{k: summary[k] for k in keys}, "gaits": gaits}


def _cell(run: dict) -> str:
    if run["fell"]:
        return f"**fell** at {run['distance_m']:.2f} m"
    if run["reached_far_edge"]:
        return f"{run['duration_s']:.0f} s"
    return f"{run['distance_m']:.2f} of {run['target_distance_m']:.2f} m by the time limit"


def markdown(runs: list[dict], offsets: list[float]) -> str:
    lines = ["| terrain | " + " | ".join(f"start dy {dy:+.2f} m" for dy in offsets) + " |"]
    lines.append("|---|" + "---|" * len(offsets))
    for terrain in dict.fromkeys(r["terrain"] for r in runs):
        cells = {r["start_dy_m"]: _cell(r) for r in runs if r["terrain"] == terrain}
        lines.append(f"| {terrain} | " + " | ".join(cells[dy] for dy in offsets) + " |")
    crossed = sum(r["reached_far_edge"] and not r["fell"] for r in runs)
    falls = sum(r["fell"] for r in runs)
    lines.append(f"\n{crossed} of {len(runs)} walks reached the far edge; {falls} fell.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dy", type=float, nargs="+", default=[-0.04, 0.0, 0.04], help="start offsets [m]")
    parser.add_argument("--terrain", nargs="+", default=list(BUNDLED), choices=BUNDLED, help="bundled terrains")
    parser.add_argument("--jobs", type=int, default=2, help="walks at a time (default 2)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "crossings.json")
    args = parser.parse_args(argv)
    jobs = [(terrain, dy) for terrain in args.terrain for dy in args.dy]
    with multiprocessing.get_context("spawn").Pool(max(1, args.jobs)) as pool:
        runs = pool.map(_walk, jobs, chunksize=1)
    args.out.write_text(json.dumps(runs, indent=2) + "\n")
    print(markdown(runs, args.dy))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
