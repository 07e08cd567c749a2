"""The console's replay read-out and controls (server GUI, every browser): shown only while the backend is a
replay (``config["replay"]``, docs/protocol.md "Replay").

A banner names the recording and says it is read-only; Pause, Play, a seek time with its button and the
playback speed put controls on the replay's ``replay/control`` key. The callbacks only hand the put to the
console's loop (``post``), the single sender.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import viser

SPEEDS = ("0.25", "0.5", "1", "2", "4", "8")  # the replay's range (backend.recording.cli)


def replay_banner(info: dict[str, Any]) -> str:
    """The banner's markdown for the ``replay`` object of a replay's config."""
    cut = " (cut short: up to its last complete chunk)" if info.get("truncated") else ""
    return (f"## REPLAY\n**{info.get('file', '?')}**, {float(info.get('duration_s') or 0.0):.1f} s{cut}: "
            "read-only, commands are refused")  # fmt: skip


class ReplayPanel:
    """``panel.show(config.get("replay"))`` after every config; ``control(action, **fields)`` puts a control."""

    def __init__(self, server: viser.ViserServer, post: Callable[[Callable[[], None]], None],
                 control: Callable[..., None]) -> None:  # fmt: skip
        gui = server.gui
        self._post, self._control = post, control
        self.folder = gui.add_folder("Replay", order=8)
        with self.folder:
            self.banner = gui.add_markdown("")
            self.pause = gui.add_button("Pause")
            self.play = gui.add_button("Play")
            self.position = gui.add_number("seek to [s]", initial_value=0.0, min=0.0, step=0.5)
            self.seek = gui.add_button("Seek")
            self.speed = gui.add_dropdown("speed", SPEEDS, initial_value="1")
        self.pause.on_click(lambda _: self._send("pause"))
        self.play.on_click(lambda _: self._send("play"))
        self.seek.on_click(lambda _: self._send("seek", t_s=float(self.position.value)))
        self.speed.on_update(lambda _: self._send("speed", speed=float(self.speed.value)))
        self.folder.visible = False
        self.info: dict[str, Any] | None = None

    def _send(self, action: str, **fields: Any) -> None:
        self._post(lambda: self._control(action, **fields))

    def show(self, info: dict[str, Any] | None) -> None:
        """Shown for a replay (its ``config["replay"]``), hidden for a live backend."""
        self.info = info
        self.folder.visible = info is not None
        if info is None:
            return
        self.banner.content = replay_banner(info)
        self.position.max = max(1.0, float(info.get("duration_s") or 0.0))  # seconds into the recording
