"""Where the backend hands messages to a recording: :class:`Tap` (does nothing) and
:class:`backend.recording.writer.Recorder` (records). Light to import: no MCAP, no Foxglove SDK."""

from __future__ import annotations

from typing import Any

from backend.recording.channels import Topic


class Tap:
    """The calls a recording answers; this one drops everything (nothing records)."""

    dropped = 0

    def put(self, topic: Topic, data: bytes, ns: int | None = None) -> None:
        """A message as it went out (its bytes), logged at ``ns`` [ns since the epoch; default now]."""

    def command(self, key: str, payload: bytes, accepted: bool, reason: str | None, t_s: float,
                ns: int | None = None) -> None:  # fmt: skip
        """A command the loop took: applied (``accepted``) or refused with ``reason``."""

    def reply(self, key: str, body: dict[str, Any]) -> None:
        """What went to one sender alone on ``key``."""


NO_RECORDING = Tap()
