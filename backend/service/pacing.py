"""The loop's clock: ticks paced to wall time, and what happens when they cannot keep it.

Contract of :class:`Pacer` (one per backend loop, used by one thread):

- After each tick, :meth:`Pacer.after_tick` sleeps until that tick's simulated time is due in wall time
  (``speed`` simulated seconds per wall second). A tick that ends more than one tick period late is a
  deadline miss.
- Time lost beyond ``max_lag_s`` (a stall: SIGSTOP, a swapped-out process, an overloaded machine) is
  dropped, never simulated in a burst: the schedule restarts from now, so after any stall the robot moves
  at most as far as the wall time since the stall allows.
- Slow running is reported, not hidden: :attr:`Pacer.slow` is true while the simulated time of the last
  ``window_s`` of wall time falls below ``slow_below`` of real time, and the events say when the loop drops
  time, when it turns slow and when it is back to real time (each kind at most once per ``event_gap_s``).
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from dataclasses import dataclass

MAX_LAG_S = 0.1  # further behind wall-clock than this, the loop drops the time instead of catching up
WINDOW_S = 1.0  # the real-time factor and the late ticks are measured over this much wall time
SLOW_BELOW = 0.9  # real-time factor under which the loop reports itself slow
REAL_TIME_AGAIN = 0.97  # ... and at or above which it is back to real time
EVENT_GAP_S = 5.0  # one event of a kind per this much wall time at most (drops are summed meanwhile)


@dataclass(frozen=True)
class LoopEvent:
    """What the pacer has to say: ``kind`` is ``overrun`` (time dropped), ``slow`` or ``real_time``."""

    kind: str
    message: str


class Pacer:
    """Paces a tick loop to wall time; see the module docstring for the contract."""

    def __init__(
        self,
        dt_s: float,
        speed: float | None,
        *,
        max_lag_s: float = MAX_LAG_S,
        window_s: float = WINDOW_S,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        """``speed`` None: no pacing (as fast as possible), and nothing is ever late."""
        self.dt_s, self.speed, self.max_lag_s, self.window_s = dt_s, speed, max_lag_s, window_s
        self._clock, self._sleep = clock, sleep
        self.deadline_misses = 0
        self.dropped_s = 0.0  # simulated time not simulated since start (stalls)
        self.slow = False
        self._anchor_wall = self._anchor_sim = 0.0
        self._window: collections.deque[tuple[float, float, bool]] = collections.deque()  # (wall, sim, late)
        self._late_in_window = 0
        self._unreported_drop_s = 0.0
        self._last_event_s: dict[str, float] = {}

    def start(self, sim_time_s: float) -> None:
        """Schedule from now: ``sim_time_s`` is due at once."""
        self._anchor_wall, self._anchor_sim = self._clock(), sim_time_s
        self._window.clear()
        self._late_in_window = 0

    @property
    def real_time_factor(self) -> float | None:
        """Simulated seconds per wall second over the window; None until two ticks are in it."""
        if len(self._window) < 2:
            return None
        (w0, s0, _), (w1, s1, _) = self._window[0], self._window[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else None

    @property
    def late_fraction(self) -> float:
        """The share of the window's ticks that ended more than one tick period late."""
        return self._late_in_window / len(self._window) if self._window else 0.0

    def after_tick(self, sim_time_s: float) -> list[LoopEvent]:
        """Wait for the tick that reached ``sim_time_s`` to be due; count, drop and report what was late."""
        now = self._clock()
        late = False
        if self.speed is not None:
            lag = now - (self._anchor_wall + (sim_time_s - self._anchor_sim) / self.speed)
            if lag < 0.0:
                self._sleep(-lag)
            elif lag > self.dt_s / self.speed:
                late = True
                self.deadline_misses += 1
                if lag > self.max_lag_s:  # a stall: drop the time, restart the schedule from now
                    self._anchor_wall, self._anchor_sim = now, sim_time_s
                    self.dropped_s += lag * self.speed
                    self._unreported_drop_s += lag * self.speed
        self._record(now, sim_time_s, late)
        return self._events(now)

    def _record(self, now: float, sim_time_s: float, late: bool) -> None:
        self._window.append((now, sim_time_s, late))
        self._late_in_window += late
        while self._window and self._window[0][0] < now - self.window_s:
            self._late_in_window -= self._window.popleft()[2]

    def _events(self, now: float) -> list[LoopEvent]:
        events = []
        if self._unreported_drop_s > 0.0 and self._may_say("overrun", now):
            events.append(
                LoopEvent(
                    "overrun",
                    f"the loop fell behind real time: {self._unreported_drop_s:.2f} s of simulated time "
                    "dropped, not simulated",
                )
            )
            self._unreported_drop_s = 0.0
        rtf = self.real_time_factor
        full = bool(self._window) and now - self._window[0][0] >= 0.9 * self.window_s
        if rtf is None or not full or self.speed is None:
            return events
        ratio = rtf / self.speed
        if not self.slow and ratio < SLOW_BELOW and self._may_say("slow", now):
            self.slow = True
            events.append(LoopEvent("slow", f"running slower than real time: {ratio:.2f}x over the last second"))
        elif self.slow and ratio >= REAL_TIME_AGAIN:
            self.slow = False
            events.append(LoopEvent("real_time", f"back to real time ({ratio:.2f}x)"))
        return events

    def _may_say(self, kind: str, now: float) -> bool:
        if now - self._last_event_s.get(kind, -float("inf")) < EVENT_GAP_S:
            return False
        self._last_event_s[kind] = now
        return True
