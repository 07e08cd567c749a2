"""One tab's notifications: one line each, at most three on screen, most of them gone after a few seconds.

``post`` shows a one-line title naming the reason (the details go to the Events
list, not into the notification); a repeat of a line already showing is
dropped (a refused 30 Hz stream is one message). Sticky notices (e-stop, lost
link) stay until the console clears them by their ``sticky`` key; the others
close by themselves after ``AUTO_CLOSE_S``. When a fourth would show, the
oldest non-sticky one goes.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from console.terrain_view import one_line

MAX_SHOWN = 3
AUTO_CLOSE_S = 5.0
LINE_CHARS = 110  # one line in the notification's width


@dataclass
class _Shown:
    line: str
    handle: Any  # viser NotificationHandle
    until_s: float  # inf for sticky
    sticky: str | None


class Notices:
    """``add`` is the tab's ``client.add_notification`` (thread-safe: callbacks and the loop both post)."""

    def __init__(self, add: Callable[..., Any], clock: Callable[[], float] = time.monotonic) -> None:
        self._add = add
        self._clock = clock
        self._shown: list[_Shown] = []
        self._lock = threading.Lock()

    @property
    def lines(self) -> list[str]:
        """The lines on screen now, oldest first."""
        with self._lock:
            self._expire()
            return [s.line for s in self._shown]

    def post(self, text: str, *, color: str = "red", sticky: str | None = None, loading: bool = False) -> None:
        """Show ``text`` as one line; ``sticky``: a key under which it stays until :meth:`clear` (a second
        post under the same key while it shows is dropped); ``loading``: with a spinner (sticky only)."""
        line = one_line(text, LINE_CHARS)
        with self._lock:
            self._expire()
            if any(s.line == line or (sticky is not None and s.sticky == sticky) for s in self._shown):
                return
            while len(self._shown) >= MAX_SHOWN:
                victim = next((s for s in self._shown if s.sticky is None), self._shown[0])
                self._drop(victim)
            seconds = None if sticky is not None else AUTO_CLOSE_S
            handle = self._add(line, "", color=color, auto_close_seconds=seconds, with_close_button=not loading,
                               loading=loading and sticky is not None)  # fmt: skip
            until = math.inf if sticky is not None else self._clock() + AUTO_CLOSE_S
            self._shown.append(_Shown(line, handle, until, sticky))

    def clear(self, sticky: str) -> None:
        """Close the sticky notice of that key, if one shows."""
        with self._lock:
            for s in [s for s in self._shown if s.sticky == sticky]:
                self._drop(s)

    def _expire(self) -> None:
        now = self._clock()
        self._shown = [s for s in self._shown if s.until_s > now]

    def _drop(self, shown: _Shown) -> None:
        self._shown.remove(shown)
        try:
            shown.handle.remove()
        except Exception:  # the tab went away meanwhile
            pass
