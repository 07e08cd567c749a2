"""The backend service's rates, timeouts and limits, checked when made.

A light module (no MuJoCo, no controller): ``hexapod backend`` checks its arguments with it before it starts
anything, so a bad argument is refused in a fraction of a second.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from backend.loading.files import BUNDLED_TERRAINS
from backend.service.intake import IntakeConfig
from backend.service.recording_toggle import RecordFolder
from backend.service.upload_parts import PART_BYTES
from backend.wire import protocol
from backend.wire.protocol import MAX_UPLOAD_BYTES


@dataclass(frozen=True, kw_only=True)
class ServiceConfig:
    """Rates, timeouts and limits of the backend service."""

    robot_id: str = "hexapod"
    state_rate_hz: float = 50.0
    speed: float | None = 1.0  # simulated seconds per wall second; None: as fast as possible
    deadman_s: float = 0.5
    lease_timeout_s: float = 3.0
    inbox_size: int = 1024
    commands_per_tick: int = 64
    # per-sender rates, staleness and refusal summaries (its inbox_size is replaced by ours)
    intake: IntakeConfig = dataclasses.field(default_factory=IntakeConfig)
    terrain_dirs: tuple[Path, ...] = (BUNDLED_TERRAINS,)  # the terrain command reads files only inside these
    max_upload_bytes: int = MAX_UPLOAD_BYTES  # terrain uploads and files; zenoh refuses larger messages too
    upload_part_bytes: int = PART_BYTES  # uploads larger than this come in parts (backend.service.upload_parts)
    # foot impedances, touch-down sensing and posture: the swings land on a loaded terrain's map and feel
    # for the ground (the terrain scenario's controller); it costs ~0.3 ms of the 2 ms tick
    compliance: bool = True
    record_folder: RecordFolder | None = None  # where the record command's recordings go (None: it is refused)

    def __post_init__(self) -> None:
        protocol.check_robot_id(self.robot_id)
        checks = {
            "state_rate_hz": (self.state_rate_hz, 0.1, 500.0),
            "deadman_s": (self.deadman_s, 0.05, 60.0),
            "lease_timeout_s": (self.lease_timeout_s, 0.1, 3600.0),
        }
        if self.speed is not None:
            checks["speed"] = (self.speed, 0.01, 100.0)
        for name, (value, low, high) in checks.items():
            if not (isinstance(value, int | float) and math.isfinite(value) and low <= value <= high):
                raise ValueError(f"{name} must be in [{low}, {high}], got {value!r}")
