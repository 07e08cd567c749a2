"""What every scenario shares: fall detection and writing DIR/summary.json."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from backend.frames import SensorFrame
from robot_model.geometry import RobotGeometry
from robot_model.rotations import quat_to_mat

FALL_HEIGHT_FRACTION = 0.6  # hip plane below 60 % of standing height: the body is on the ground
# Past ~46 deg of roll the COG is beyond the outer feet (0.69 m out, 0.66 m up): the robot goes over.
# A robot that rolls 35 deg on its outer feet and comes back has not fallen.
FALL_TILT_RAD = math.radians(45.0)


def has_fallen(frame: SensorFrame, geom: RobotGeometry, ground_z_m: float = 0.0) -> bool:
    """True when the body touches the ground, is down (its hip plane over ``ground_z_m``, the ground under
    it), or is tipped past recovery (ground truth)."""
    up_z = quat_to_mat(frame.body_quat_wxyz)[2, 2]
    low = frame.body_pos_w_m[2] - ground_z_m < FALL_HEIGHT_FRACTION * geom.body.standing_height_m
    return bool(frame.body_on_ground or low or up_z < math.cos(FALL_TILT_RAD))


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def write_summary(out_dir: str | Path, summary: dict[str, Any]) -> Path:
    """Write ``summary`` as DIR/summary.json (creating DIR) and return the path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "summary.json"
    path.write_text(json.dumps(_jsonable(summary), indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return path
