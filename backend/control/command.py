"""What an operator may ask of the robot, and every limit on it, defined once.

:class:`Command` is the controller's input (a body-frame velocity, a gait and
its parameters, a push); :func:`validate_command` is the one check that a
command is within what the robot could ever do. The limits below are read by
the controller, by the wire protocol (``backend.wire.messages``: a message over
them is refused before it reaches the loop), by the service's ``config``
message (so that a client learns them instead of typing them again) and by the
CLI.

No MuJoCo, no Zenoh: pure values and checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from backend.control.gaits import Gait, GaitParams
from robot_model.geometry import REFERENCE, RobotGeometry

if TYPE_CHECKING:
    from backend.frames import PushRequest

MAX_SPEED_MPS = 1.0  # beyond any gait: commands above are refused, not clamped
MAX_YAW_RATE_RAD_S = 2.0  # [rad/s], likewise
PUSH_MAX_FORCE_N = 5000.0  # a push test, roughly a shove by a person braced against the robot's 100+ kg
PUSH_MAX_DURATION_S = 10.0
MAX_RESET_OFFSET_M = 1000.0  # a reset (or an upload's start pose) farther from the origin is a typo
MAX_COMMAND_BYTES = 16 * 1024  # a command is a few hundred bytes; anything larger is refused unread
MAX_UPLOAD_BYTES = 256 * 1024 * 1024  # a terrain upload or file (the console and the backend both hold to it)
MAX_STAMP_S = 1e11  # a timestamp [s since the epoch] beyond the year 5000 is garbage


def limits() -> dict[str, float | int]:
    """The limits as the ``config`` message publishes them (names with units)."""
    return {
        "max_speed_mps": MAX_SPEED_MPS,
        "max_yaw_rate_rad_s": MAX_YAW_RATE_RAD_S,
        "max_push_n": PUSH_MAX_FORCE_N,
        "max_push_duration_s": PUSH_MAX_DURATION_S,
        "max_reset_offset_m": MAX_RESET_OFFSET_M,
        "max_command_bytes": MAX_COMMAND_BYTES,
        "max_upload_bytes": MAX_UPLOAD_BYTES,
    }


@dataclass(frozen=True)
class Command:
    """What the operator asks for: a body-frame velocity, optionally a gait and its parameters."""

    vx_mps: float = 0.0
    vy_mps: float = 0.0
    yaw_rate_rad_s: float = 0.0
    gait: Gait | None = None
    params: GaitParams | None = None
    push: PushRequest | None = None  # applied once per PushRequest object
    auto_gait: bool = False  # rolling gait choice from the terrain ahead and the margin (``gait`` ignored)


def validate_command(command: Command, geom: RobotGeometry = REFERENCE) -> str | None:
    """Why a command must be refused, or None. Finite, and within what the robot could ever do."""
    from backend.frames import PushRequest  # frames reads the push limits from here

    values = {"vx_mps": command.vx_mps, "vy_mps": command.vy_mps, "yaw_rate_rad_s": command.yaw_rate_rad_s}
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            return f"{name} must be a finite number, got {value!r}"
    if math.hypot(command.vx_mps, command.vy_mps) > MAX_SPEED_MPS:
        return f"speed {math.hypot(command.vx_mps, command.vy_mps):.2f} m/s is beyond {MAX_SPEED_MPS} m/s"
    if abs(command.yaw_rate_rad_s) > MAX_YAW_RATE_RAD_S:
        return f"yaw rate {command.yaw_rate_rad_s:.2f} rad/s is beyond {MAX_YAW_RATE_RAD_S} rad/s"
    if command.gait is not None and not isinstance(command.gait, Gait):
        return f"gait must be one of {[g.value for g in Gait]}, got {command.gait!r}"
    if command.params is not None and not isinstance(command.params, GaitParams):
        return "params must be GaitParams"
    if command.push is not None:
        if not isinstance(command.push, PushRequest):
            return "push must be a PushRequest"
        return command.push.problem(geom.body.shell_half_size_m)
    return None
