"""Commands on their way from Zenoh to the control loop: e-stops first, floods contained, stale commands
refused, refusals summarised.

Commands other than e-stops wait in a zenoh ``RingChannel`` (the newest
``inbox_size``; no Python, no GIL per sample, so a flood of tens of thousands
per second costs the loop nothing until it looks) and the loop pulls at most
``pull_per_tick`` of them per tick into an :class:`Intake`
(:func:`pull_samples`); e-stops wait in a ring of their own, which the loop
empties first in every tick (:func:`pull_estops`). Each sample
carries the backend's own arrival timestamp (``timestamping`` on in its
session), so the wait is known however late the loop pulls it.
Everything is keyed by a *sender* string, taken from the command's key (the
per-user command keys the ACL enforces, see :func:`sender_of`):

- **e-stops** have their own queue (:meth:`offer_estop`, :meth:`take_estops`),
  never rate-limited; the loop takes them first on every tick. The queue keeps
  the newest ``estop_queue`` e-stops, so no flood can make the loop miss one
  (a stop is idempotent: ten thousand queued are one stop).
- **other commands** pass a per-sender token bucket (``rate_per_s``,
  ``burst``) as they are pulled, before they are stored: a flooding sender's
  surplus costs a few microseconds each and never pushes other senders'
  commands out of the intake. The intake's inbox is bounded; what it drops
  (oldest first) is counted. The zenoh ring's own overwrites are not
  observable; ``pull_per_tick`` is set so that the loop pulls faster than the
  fastest flood measured (docs/performance.md).
- **staleness** (:meth:`stale_reason`): a command that waited in the inbox
  longer than ``max_wait_s``, whose ``stamp_s`` (sender's clock, seconds since
  the epoch) is older than ``max_age_s``, or that arrived before the loop had
  ``settle_s`` to catch up after a *stall* (a gap of more than ``stall_s``
  between ticks: the process was frozen or starved, and what arrives first
  was buffered meanwhile) is refused as stale, before it can claim the lease.
- **reports**: drops are counted (:attr:`counts`, in the state) and reported
  as at most one event per ``report_s`` (:meth:`drop_report`); refusal events
  pass at most ``refusals_per_window`` per sender per ``report_s``, the rest
  are counted and summarised once per window (:meth:`admit_refusal`,
  :meth:`refusal_summaries`).
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass, field
from typing import Any

from backend.wire import protocol

MAX_SENDERS = 4096  # rate buckets kept; beyond, all are forgotten (a sender naming itself anew is #25's to stop)


@dataclass(frozen=True, kw_only=True)
class IntakeConfig:
    """Limits of the command intake (see the module docstring)."""

    inbox_size: int = 1024
    pull_per_tick: int = 512  # samples taken from the zenoh ring per 2 ms tick: 256 k/s
    estop_queue: int = 1024
    rate_per_s: float = 100.0  # commands per second per sender, e-stops excepted (the console sends ~30)
    burst: int = 100
    max_wait_s: float = 0.5
    max_age_s: float = 1.0
    stall_s: float = 1.0
    settle_s: float = 0.25
    report_s: float = 1.0
    refusals_per_window: int = 5

    def __post_init__(self) -> None:
        for name in ("inbox_size", "pull_per_tick", "estop_queue", "burst", "refusals_per_window"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("rate_per_s", "max_wait_s", "max_age_s", "stall_s", "settle_s", "report_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


@dataclass(frozen=True)
class Received:
    """One command as it arrived: who sent it (see :func:`sender_of`), its key and payload, and when [monotonic s]."""

    sender: str
    key: str
    payload: bytes
    received_s: float


def sender_of(key: str) -> str:
    """Who sent a command: its key's chunks between ``cmd/`` and the command name (``alice``, or
    ``console/alice`` for a console's user; the ACL lets each user put only under its own), else the
    default operator. The payload's ``operator`` never counts (backend.wire.protocol.Keys.command_source)."""
    _, found, rest = key.partition("/cmd/")
    sender = rest.rpartition("/")[0] if found else ""
    return sender or protocol.DEFAULT_OPERATOR


@dataclass
class _Bucket:
    tokens: float
    at_s: float


@dataclass
class _Window:
    """One sender's refusals in the current report window."""

    start_s: float
    shown: int = 0
    hidden: collections.Counter[str] = field(default_factory=collections.Counter)
    last_reason: str = ""


class Intake:
    """See the module docstring. Callback threads call ``offer*``; the loop calls everything else."""

    def __init__(self, config: IntakeConfig | None = None) -> None:
        self.config = config or IntakeConfig()
        self._inbox: collections.deque[Received] = collections.deque(maxlen=self.config.inbox_size)
        self._estops: collections.deque[Received] = collections.deque(maxlen=self.config.estop_queue)
        self._buckets: dict[str, _Bucket] = {}
        self._lock = threading.Lock()  # the buckets and counters (callbacks may run on several threads)
        self.counts = {"inbox_full": 0, "rate_limited": 0, "stale": 0}
        self._reported = dict(self.counts)
        self._rate_limited_by: collections.Counter[str] = collections.Counter()
        self._report_s: float | None = None
        self._last_tick_s: float | None = None
        self._settled_s = float("-inf")  # commands received before this were buffered during a stall
        self._windows: dict[str, _Window] = {}

    # ---------------------------------------------------------------- arrivals (loop or callback threads)

    def offer(self, key: str, payload: bytes, now_s: float) -> None:
        """A command other than an e-stop, received at ``now_s``: stored unless its sender is over the rate."""
        sender = sender_of(key)
        cfg = self.config
        with self._lock:
            bucket = self._buckets.get(sender)
            if bucket is None:
                if len(self._buckets) >= MAX_SENDERS:
                    self._buckets.clear()
                bucket = self._buckets[sender] = _Bucket(float(cfg.burst), now_s)
            bucket.tokens = min(float(cfg.burst), bucket.tokens + (now_s - bucket.at_s) * cfg.rate_per_s)
            bucket.at_s = now_s
            if bucket.tokens < 1.0:
                self.counts["rate_limited"] += 1
                self._rate_limited_by[sender] += 1
                return
            bucket.tokens -= 1.0
            if len(self._inbox) == self._inbox.maxlen:
                self.counts["inbox_full"] += 1
            self._inbox.append(Received(sender, key, payload, now_s))

    def offer_estop(self, key: str, payload: bytes, now_s: float) -> None:
        """An e-stop: always stored (the oldest of ``estop_queue`` unread ones gives way)."""
        self._estops.append(Received(sender_of(key), key, payload, now_s))

    # ---------------------------------------------------------------- the loop

    def tick(self, now_s: float) -> None:
        """Called first in every tick: notes a stall (a gap of more than ``stall_s`` since the last tick)."""
        if self._last_tick_s is not None and now_s - self._last_tick_s > self.config.stall_s:
            self._settled_s = now_s + self.config.settle_s
        self._last_tick_s = now_s

    def take_estops(self) -> list[Received]:
        """Every e-stop waiting, oldest first."""
        taken = []
        while self._estops:
            taken.append(self._estops.popleft())
        return taken

    def take(self, limit: int) -> list[Received]:
        """Up to ``limit`` other commands, oldest first."""
        taken = []
        while self._inbox and len(taken) < limit:
            taken.append(self._inbox.popleft())
        return taken

    def stale_reason(self, item: Received, stamp_s: float | None, now_s: float, wall_s: float) -> str | None:
        """Why ``item`` is stale (and counted), or None: ``now_s`` monotonic, ``wall_s`` epoch seconds."""
        cfg = self.config
        reason = None
        if item.received_s < self._settled_s:
            reason = "stale: sent while the backend was stalled; send it again"
        elif now_s - item.received_s > cfg.max_wait_s:
            reason = f"stale: waited {now_s - item.received_s:.2f} s in the inbox (limit {cfg.max_wait_s:g} s)"
        elif stamp_s is not None and wall_s - stamp_s > cfg.max_age_s:
            reason = f"stale: stamped {wall_s - stamp_s:.2f} s ago (limit {cfg.max_age_s:g} s)"
        if reason is not None:
            self.counts["stale"] += 1
        return reason

    def drop_report(self, now_s: float) -> str | None:
        """At most once per ``report_s``: what was dropped since the last report, or None when nothing was."""
        if self._report_s is not None and now_s - self._report_s < self.config.report_s:
            return None
        with self._lock:
            counts = dict(self.counts)
            by_sender = self._rate_limited_by.most_common(3)
            self._rate_limited_by.clear()
        new = {k: counts[k] - self._reported[k] for k in ("inbox_full", "rate_limited")}
        if not any(new.values()):
            return None
        since = "since start" if self._report_s is None else f"in the last {now_s - self._report_s:.1f} s"
        self._report_s, self._reported = now_s, counts
        parts = []
        if new["rate_limited"]:
            who = ", ".join(f"{sender} {n:,}" for sender, n in by_sender)
            parts.append(f"{new['rate_limited']:,} over the {self.config.rate_per_s:g}/s per-sender rate ({who})")
        if new["inbox_full"]:
            parts.append(f"{new['inbox_full']:,} pushed out of the full inbox")
        return f"commands dropped {since}: {'; '.join(parts)}"

    def admit_refusal(self, sender: str, command: str, reason: str, now_s: float) -> bool:
        """Whether this refusal may be an event of its own; if not it is counted for the sender's summary."""
        window = self._windows.get(sender)
        if window is None:
            window = self._windows[sender] = _Window(now_s)
        if window.shown < self.config.refusals_per_window:
            window.shown += 1
            return True
        window.hidden[command] += 1
        window.last_reason = reason
        return False

    def refusal_summaries(self, now_s: float) -> list[tuple[str, int, str]]:
        """(sender, count, summary) for each sender whose report window ended with refusals not shown."""
        summaries = []
        for sender, window in list(self._windows.items()):
            elapsed = now_s - window.start_s
            if elapsed < self.config.report_s:
                continue
            del self._windows[sender]
            total = sum(window.hidden.values())
            if total:
                kinds = ", ".join(f"{n:,} {name}" for name, n in window.hidden.most_common())
                message = (
                    f"{total:,} more commands from {sender} refused in the last {elapsed:.1f} s ({kinds}); "
                    f"last: {window.last_reason}"
                )
                summaries.append((sender, total, message))
        return summaries

    @property
    def waiting(self) -> int:
        return len(self._inbox)


def pull_estops(ring: Any, intake: Intake, now_s: float, wall_s: float) -> int:
    """Move every e-stop waiting in their own zenoh ring subscriber into ``intake``'s e-stop queue (no Python
    callback, so no thread has to win the GIL before an e-stop is queued); returns how many."""
    taken = 0
    while (sample := ring.try_recv()) is not None:
        taken += 1
        intake.offer_estop(str(sample.key_expr), sample.payload.to_bytes(), _arrived_s(sample, now_s, wall_s))
    return taken


def _arrived_s(sample: Any, now_s: float, wall_s: float) -> float:
    """When ``sample`` reached the backend's session [monotonic s], from its arrival timestamp."""
    stamp = sample.timestamp
    return now_s if stamp is None else now_s - max(0.0, wall_s - stamp.get_time_as_ntp64().as_secs_f64())


def pull_samples(ring: Any, intake: Intake, now_s: float, wall_s: float, skip_suffix: str) -> int:
    """Move up to ``pull_per_tick`` samples from a zenoh ring subscriber into ``intake`` (keys ending in
    ``skip_suffix`` skipped: they have their own subscriber); returns how many were taken. ``now_s`` monotonic,
    ``wall_s`` epoch seconds of the same moment."""
    taken = 0
    while taken < intake.config.pull_per_tick and (sample := ring.try_recv()) is not None:
        taken += 1
        key = str(sample.key_expr)
        if key.endswith(skip_suffix):
            continue
        intake.offer(key, sample.payload.to_bytes(), _arrived_s(sample, now_s, wall_s))
    return taken
