"""The bundled sample terrains' index, ``static/terrains/index.json`` (written by ``backend.perception.samples``):
one entry per sample with its ``name``, ``file`` and documented ``start_pose_xy_yaw``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

SAMPLES_INDEX = Path(__file__).parents[2] / "static" / "terrains" / "index.json"


def read_index(index: Path = SAMPLES_INDEX) -> list[dict[str, Any]]:
    """The index's entries; [] when the file is missing or is not an index."""
    try:
        return list(json.loads(index.read_text())["terrains"])
    except (OSError, ValueError, KeyError, TypeError):
        return []


def start_pose(entry: dict[str, Any]) -> tuple[float, float, float] | None:
    """An entry's start pose (x [m], y [m], yaw [rad]), or None when it documents none."""
    pose = entry.get("start_pose_xy_yaw")
    if pose is None:
        return None
    x, y, yaw = pose
    return float(x), float(y), float(yaw)


def documented_start(path: Path) -> tuple[float, float, float] | None:
    """The start pose the index beside ``path`` documents for it (a bundled sample), or None."""
    path = Path(path)
    for entry in read_index(path.parent / "index.json"):
        if entry.get("file") == path.name:
            return start_pose(entry)
    return None
