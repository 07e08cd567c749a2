"""The backend's Record toggle: the ``record`` command starts a new MCAP recording in the backend's recording
folder, and stops it.

:class:`SwitchTap` is the one tap the backend and its publisher hand messages to. It forwards to the
recording of the moment (``--record``'s, a toggled one, or none) and keeps the newest latched messages
(config, description, maps), so a recording started mid-run begins with them and replays on its own.

:class:`RecordToggle` starts and stops toggled recordings. Called on the loop thread, it never touches the
disk there: a new file is opened, and a stopped one finished, on a short-lived thread of its own, and the
outcome comes back as an event (``record``) and, for the operator who asked, a private reply. Limits:

- recording from the console is off unless the backend was given a folder (``--record-dir``);
- a toggled recording stops by itself when its file reaches ``max_bytes`` (``--record-max-mb``) or its
  recorder fails (a full disk), with an event saying so;
- a start is refused when the folder's ``.mcap`` files already hold ``budget_bytes`` (``--record-budget-mb``),
  so toggling cannot fill the disk: the folder stays under the budget plus one file.

The file is named ``<robot_id>-<UTC date>-<time>.mcap`` (a ``-2``, ``-3`` ... when that exists), never by the
operator: a command names no path.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from backend.recording.channels import LATCHED, Topic
from backend.recording.tap import NO_RECORDING, Tap
from backend.wire.protocol import ProtocolError

MIB = 1024 * 1024
CHECK_S = 0.5  # how often the loop looks at a toggled recording's size and health


class SwitchTap(Tap):
    """Forwards to ``current`` (swapped by :class:`RecordToggle`); keeps the newest latched messages."""

    def __init__(self, initial: Tap = NO_RECORDING) -> None:
        self.current = initial
        self.latched: dict[Topic, bytes] = {}

    @property
    def dropped(self) -> int:  # type: ignore[override]
        return self.current.dropped

    def put(self, topic: Topic, data: bytes, ns: int | None = None) -> None:
        if topic in LATCHED:
            self.latched[topic] = data
        self.current.put(topic, data, ns)

    def command(self, key: str, payload: bytes, accepted: bool, reason: str | None, t_s: float,
                ns: int | None = None) -> None:  # fmt: skip
        self.current.command(key, payload, accepted, reason, t_s, ns)

    def reply(self, key: str, body: dict[str, Any]) -> None:
        self.current.reply(key, body)


@dataclass(frozen=True)
class RecordFolder:
    """Where toggled recordings go and how large they may grow."""

    path: Path
    max_bytes: int = 512 * MIB  # one toggled recording stops here
    budget_bytes: int = 4096 * MIB  # a start is refused once the folder's .mcap files hold this much

    def __post_init__(self) -> None:
        if self.max_bytes < MIB or self.budget_bytes < MIB:
            raise ValueError("a recording's size limit and the folder's budget must each be at least 1 MB")


@dataclass
class _Toggled:
    recorder: Any  # backend.recording.writer.Recorder
    name: str
    operator: str
    started_wall_s: float


class RecordToggle:
    """The ``record`` command's side of the backend (see the module docstring).

    ``notify(kind, message, operator, ok)`` is called from the helper threads with each outcome; the backend
    turns it into an event and the operator's private reply."""

    def __init__(self, tap: SwitchTap, folder: RecordFolder | None, robot_id: str,
                 notify: Callable[[str, str, str, bool], None], *, cli_file: Path | None = None) -> None:  # fmt: skip
        self.tap, self.folder, self.robot_id = tap, folder, robot_id
        self._notify = notify
        self._cli_file = cli_file  # --record's file: it runs from start to end, the toggle leaves it alone
        self._cli_started_s = time.time()
        self._active: _Toggled | None = None
        self._starting = False  # a start in progress on its thread (a stopped file may still be finishing)
        self._threads: list[threading.Thread] = []
        self._checked_s = 0.0

    # ------------------------------------------------------------ the loop thread

    def start(self, operator: str) -> str:
        """Begin a start (the event message), or ProtocolError saying why not."""
        if self._cli_file is not None:
            raise ProtocolError(f"this backend records everything to {self._cli_file.name} already (--record)")
        if self.folder is None:
            raise ProtocolError("recording is off in this backend: start it with --record-dir FOLDER")
        if self._active is not None:
            raise ProtocolError(f"already recording to {self._active.name} (started by {self._active.operator})")
        if self._starting:
            raise ProtocolError("a recording is starting: try again in a moment")
        self._starting = True
        self._spawn(self._open, operator)
        return f"recording requested by {operator}"

    def stop(self, operator: str, reason: str | None = None) -> str:
        """Stop the toggled recording now (nothing more goes to it); its file is finished on a thread."""
        active = self._active
        if active is None:
            if self._cli_file is not None:
                raise ProtocolError(f"the --record recording to {self._cli_file.name} runs until the backend stops")
            raise ProtocolError("nothing is recording" + (": a recording is starting" if self._starting else ""))
        self.tap.current, self._active = NO_RECORDING, None
        self._spawn(self._finish, active, reason or f"stopped by {operator}")
        return f"recording to {active.name} stopping ({reason or f'stopped by {operator}'})"

    def check(self, now_s: float) -> str | None:
        """Every CHECK_S: a toggled recording over its size or failed is stopped (the event message)."""
        active = self._active
        if active is None or now_s - self._checked_s < CHECK_S:
            return None
        self._checked_s = now_s
        if active.recorder.failed is not None:
            return self.stop(active.operator, active.recorder.failed)
        assert self.folder is not None
        if _size(active.recorder) >= self.folder.max_bytes:
            return self.stop(active.operator, f"it reached the {self.folder.max_bytes / MIB:g} MB limit")
        return None

    def status(self) -> dict[str, Any] | None:
        """The state's ``recording`` field: what records now, or None."""
        active = self._active
        if active is not None:
            since = time.time() - active.started_wall_s
            return {"file": active.name, "since_s": round(since, 1), "bytes": _size(active.recorder), "toggled": True}
        current = self.tap.current
        if self._cli_file is not None and current is not NO_RECORDING:
            since = time.time() - self._cli_started_s
            return {"file": self._cli_file.name, "since_s": round(since, 1), "bytes": _size(current), "toggled": False}
        return None

    def close(self) -> None:
        """Stop a toggled recording and wait for its file to be finished (the backend's shutdown; a start in
        progress is waited for first, so the recording it opens is finished too)."""
        for thread in list(self._threads):
            thread.join(timeout=30.0)
        if self._active is not None:
            self.stop(self._active.operator, "the backend is stopping")
        for thread in list(self._threads):
            thread.join(timeout=30.0)

    # ------------------------------------------------------------ helper threads

    def _spawn(self, target: Callable[..., None], *args: Any) -> None:
        self._threads = [t for t in self._threads if t.is_alive()]
        thread = threading.Thread(target=target, args=args, name="record-toggle", daemon=True)
        self._threads.append(thread)
        thread.start()

    def _open(self, operator: str) -> None:
        from backend.recording.writer import Recorder, RecordingLimits

        assert self.folder is not None
        try:
            self.folder.path.mkdir(parents=True, exist_ok=True)
            held = sum(p.stat().st_size for p in self.folder.path.glob("*.mcap") if p.is_file())
            if held >= self.folder.budget_bytes:
                raise ProtocolError(
                    f"the recording folder holds {held / MIB:,.0f} MB of recordings, over its "
                    f"{self.folder.budget_bytes / MIB:,.0f} MB budget: move some away first"
                )
            path = _new_path(self.folder.path, self.robot_id)
            limits = RecordingLimits(max_bytes=None)  # no rotation: the toggle stops it at its limit
            recorder = Recorder(path, robot_id=self.robot_id, source="backend", limits=limits)
        except (OSError, ProtocolError) as err:
            self._starting = False
            self._notify("refused", str(err), operator, False)
            return
        for topic, data in list(self.tap.latched.items()):  # the newest config, description and maps first
            recorder.put(topic, data)
        self._active = _Toggled(recorder, path.name, operator, time.time())
        self.tap.current = recorder
        self._starting = False
        self._notify("record", f"recording to {path.name} (started by {operator})", operator, True)

    def _finish(self, active: _Toggled, reason: str) -> None:
        recorder = active.recorder
        recorder.close()
        size = sum(p.stat().st_size for p in recorder.files if p.exists())
        done = f"recording to {active.name} stopped ({reason}): {recorder.written:,} messages, {size / MIB:.1f} MB"
        self._notify("record", done + (f", {recorder.dropped:,} dropped" if recorder.dropped else ""),
                     active.operator, True)  # fmt: skip


def _size(recorder: Any) -> int:
    """Bytes a recorder has written so far, as its writer thread last counted them (no disk access here)."""
    return int(getattr(recorder, "bytes_written", 0))


def _new_path(folder: Path, robot_id: str) -> Path:
    stem = f"{robot_id}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}"
    path, n = folder / f"{stem}.mcap", 1
    while path.exists():
        n += 1
        path = folder / f"{stem}-{n}.mcap"
    return path
