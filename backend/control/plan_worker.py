"""The planner's side of plan-ahead: a replica of the gait planner that plans the next step in advance.

The servo tick never plans (backend.control.plan_ahead). It tells the planner
what happened, as messages in order (a new request, a foot that touched down,
the contacts, ...), and takes finished plans back. :class:`PlanWorker` keeps
a replica of the :class:`~backend.control.planner.GaitPlanner` that applies the
same messages, and after every change plans speculatively on a copy:

* the **boundary plan**: the step after the current one, as the planner would
  plan it at the current step's end, assuming the contacts stay as last heard;
* an **interrupt**: a touch-down re-plan of the current step from a given
  future instant (``GaitPlanner.touch_down``).

A result names the *basis* it was planned on (the sequence number of the
last message that changed the planner's state) and, for a boundary plan, the
contacts it assumed on the legs whose contact decides it. The tick adopts a
result only while both still hold, and then tells the worker to commit the
same copy (:class:`Adopt`): the two replicas stay equal by construction.

Runners move messages and results: :class:`SyncRunner` in-process, in simulated
time (a message sent at tick k is planned on at tick k + ``latency_ticks``:
reproducible, for scenarios and tests), :class:`ProcessRunner` in a spawned
worker process (the real-time backend: a Python thread would hold the GIL
for up to the switch interval; docs/performance.md). Both pickle the same
way, with the robot geometry and terrain maps passed by reference
(:class:`SharedObjects`).
"""

from __future__ import annotations

import io
import os
import pickle
import queue
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from backend.control.plan_process import PlannerProcess, start_planner_process
from backend.control.planner import GaitPlanner, PlannerEvent
from backend.control.trajectory import HoldTrajectory
from robot_model.geometry import N_LEGS

WORKER_START_S = 60.0  # the planner process imports numpy, scipy and the planner before its first plan
READY, STOP = b"ready", b""  # from the worker once imported; to the worker: exit
WORKER_JOIN_S = 2.0  # a worker process that has not exited this long after its stop message is terminated
# On a loaded machine the tick's process gets the CPU before the planner's (a plan a little later only makes
# the tick coast or hold, a tick late misses the servo deadline), but not so much before that a busy
# machine starves the planner: at 10 a suite on two cores held the robot's stops back by seconds.
WORKER_NICENESS = 4


class SharedObjects:
    """Large immutable objects (the geometry, terrain maps) pickled by key, not by value.

    Each side registers the same object under the same key; a pickled planner
    then refers to it instead of carrying it (a 401^2 map is ~1.3 MB)."""

    def __init__(self) -> None:
        self._by_key: dict[str, object] = {}
        self._keys: dict[int, str] = {}

    def register(self, key: str, obj: object) -> None:
        old = self._by_key.get(key)
        if old is not None:
            self._keys.pop(id(old), None)
        self._by_key[key], self._keys[id(obj)] = obj, key

    def dumps(self, obj: object) -> bytes:
        buffer = io.BytesIO()
        pickler = pickle.Pickler(buffer, protocol=pickle.HIGHEST_PROTOCOL)
        pickler.persistent_id = lambda obj: self._keys.get(id(obj))  # type: ignore[method-assign]
        pickler.dump(obj)
        return buffer.getvalue()

    def loads(self, data: bytes) -> Any:
        unpickler = pickle.Unpickler(io.BytesIO(data))
        unpickler.persistent_load = self._by_key.__getitem__  # type: ignore[method-assign]
        return unpickler.load()


# --- messages, tick -> worker -------------------------------------------------------------
@dataclass(frozen=True)
class Call:
    """A call on the planner that changes its state: ``GaitPlanner.<method>(*args)``, on both replicas."""

    method: str
    args: tuple[Any, ...] = ()


@dataclass(frozen=True)
class Share:
    """Register a large object under ``key`` on the worker's side (sent by value once)."""

    key: str
    obj: object


@dataclass(frozen=True)
class Init:
    """Start from this planner (SharedObjects.dumps of a GaitPlanner)."""

    planner: bytes


@dataclass(frozen=True)
class Contact:
    """The observer's contacts now (does not change the basis: results carry what they assumed)."""

    contact: tuple[bool, ...] | None


@dataclass(frozen=True)
class Interrupt:
    """Plan ``GaitPlanner.touch_down(start_s, reason, body_height_m, step_out_w_m, halt=halt)`` on a copy."""

    request_id: int
    start_s: float
    reason: str
    body_height_m: float | None
    step_out_w_m: np.ndarray | None
    halt: bool = False


@dataclass(frozen=True)
class Adopt:
    """The tick adopted result ``result_id``: the worker commits the copy it planned it on."""

    result_id: int


@dataclass(frozen=True)
class Held:
    """A boundary plan was late: the tick finished the step with ``contact`` and holds the stance for
    ``duration_s`` (``GaitPlanner.hold_at_boundary``); the worker does the same."""

    contact: tuple[bool, ...] | None
    duration_s: float


Message = Init | Call | Share | Contact | Interrupt | Adopt | Held
CHANGES_BASIS = (Init, Call, Adopt, Held)  # message types after which earlier plans no longer hold


class ResultKind(Enum):
    BOUNDARY = "boundary"  # the step after the current one
    INTERRUPT = "interrupt"  # a touch-down re-plan of the current step


@dataclass(frozen=True)
class PlanResult:
    """A finished plan: the planner replica after it (pickled), and what it was planned on."""

    result_id: int
    kind: ResultKind
    basis: int  # sequence number of the last state-changing message it saw
    step_index: int  # of the current step it was planned from
    assumed_contact: tuple[bool | None, ...]  # per leg, the contact it assumed (None: does not matter)
    planner: bytes  # GaitPlanner after the plan (SharedObjects.dumps)
    events: tuple[PlannerEvent, ...]
    planning_s: float  # wall time it took
    request_id: int = -1  # an interrupt's request
    accepted: bool = True  # an interrupt: False when there was nothing to put down


def deciding_legs(planner: GaitPlanner) -> frozenset[int]:
    """The legs whose contact at the current step's end decides the next step (``GaitPlanner._finish_step``):
    swing feet still in the air (late), the feet whose seek found no ground, and, on a map in the gaits that
    stand on four feet or more, the standing feet (bearing no load)."""
    step = planner._step
    if step is None or planner._landing_depth_m is None:
        return frozenset()
    legs = set(planner._ungrounded)
    legs |= {leg for leg, s in step.swings.items() if not isinstance(s, HoldTrajectory) and leg not in step.held}
    if planner._mapped and len(step.swing_legs) <= 2 and not step.held:
        legs |= {leg for leg in range(N_LEGS) if leg not in step.swings}
    return frozenset(legs)


@dataclass
class PlanWorker:
    """The planner replica: applies messages in order, commits adopted plans, plans ahead on copies.

    ``delay_s`` is injected planning time (tests: a deliberately slow planner)."""

    shared: SharedObjects
    planner: GaitPlanner | None = None
    delay_s: float = 0.0
    _seq: int = 0
    _basis: int = 0
    _contact: tuple[bool, ...] | None = None
    _copies: dict[int, GaitPlanner] = field(default_factory=dict)
    _next_id: int = 0
    _planned: tuple[int, tuple[bool | None, ...]] | None = None  # (basis, assumed contact) of the last boundary plan
    _interrupts: list[Interrupt] = field(default_factory=list)

    def apply(self, message: Message) -> None:
        self._seq += 1
        if isinstance(message, CHANGES_BASIS):
            self._basis = self._seq
        if isinstance(message, Share):
            self.shared.register(message.key, message.obj)
            return
        if isinstance(message, Init):
            self.planner = self.shared.loads(message.planner)
            self._copies.clear()
            return
        assert self.planner is not None
        if isinstance(message, Call):
            getattr(self.planner, message.method)(*message.args)
            self._copies.clear()
        elif isinstance(message, Contact):
            self._contact = message.contact
        elif isinstance(message, Interrupt):
            self._interrupts.append(message)
        elif isinstance(message, Adopt):
            adopted = self._copies.pop(message.result_id, None)
            if adopted is None:
                raise RuntimeError(f"plan {message.result_id} adopted but not planned here")
            self.planner = adopted
            self._copies.clear()
        elif isinstance(message, Held):
            self.planner.hold_at_boundary(message.contact, message.duration_s)
            self._copies.clear()
        self.planner.drain_events()  # the tick's replica reported them

    @property
    def seq(self) -> int:
        return self._seq

    def plan(self) -> list[PlanResult]:
        """The plans the messages so far call for: each pending interrupt, and the boundary plan when the
        basis or the deciding contacts changed since the last one."""
        if self.planner is None or self.planner._step is None:
            return []
        results = [self._interrupt(i) for i in self._interrupts]
        self._interrupts.clear()
        legs = deciding_legs(self.planner)
        contact = self._contact
        assumed = tuple((None if contact is None or leg not in legs else bool(contact[leg])) for leg in range(N_LEGS))
        if self._planned != (self._basis, assumed):
            self._planned = (self._basis, assumed)
            results.append(self._boundary(assumed))
        return results

    def _copy(self) -> GaitPlanner:
        return self.shared.loads(self.shared.dumps(self.planner))

    def _finish(
        self, copy: GaitPlanner, kind: ResultKind, assumed: tuple[bool | None, ...], t0: float, **kw: Any
    ) -> PlanResult:
        if self.delay_s > 0.0:
            _busy_wait(self.delay_s)
        self._next_id += 1
        self._copies[self._next_id] = copy
        events = tuple(copy.drain_events())
        assert self.planner is not None and self.planner._step is not None
        return PlanResult(
            self._next_id,
            kind,
            self._basis,
            self.planner._step.index,
            assumed,
            self.shared.dumps(copy),
            events,
            time.perf_counter() - t0,
            **kw,
        )

    def _boundary(self, assumed: tuple[bool | None, ...]) -> PlanResult:
        t0 = time.perf_counter()
        copy = self._copy()
        assert copy._step is not None
        contact = None if self._contact is None else tuple(self._contact)
        copy.update(copy._step.t_end_s, contact)
        return self._finish(copy, ResultKind.BOUNDARY, assumed, t0)

    def _interrupt(self, request: Interrupt) -> PlanResult:
        t0 = time.perf_counter()
        copy = self._copy()
        accepted = copy.touch_down(
            request.start_s, request.reason, request.body_height_m, request.step_out_w_m, halt=request.halt
        )
        none = (None,) * N_LEGS
        return self._finish(copy, ResultKind.INTERRUPT, none, t0, request_id=request.request_id, accepted=accepted)


def _encode(shared: SharedObjects, message: Message) -> bytes:
    """A message as bytes for the worker; a Share by value (its object is registered on this side already)."""
    if isinstance(message, Share):
        return pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    return shared.dumps(message)


def _busy_wait(seconds: float) -> None:
    """Spend ``seconds`` of CPU in Python (holding the GIL, like the planner's own code)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


class SyncRunner:
    """Plans in-process, in simulated time: what is sent before tick k is planned on at tick k +
    ``latency_ticks`` (within ``poll``), so a scenario gives the same figures every run."""

    def __init__(self, latency_ticks: int = 0, delay_s: float = 0.0) -> None:
        if latency_ticks < 0:
            raise ValueError(f"latency_ticks must be >= 0, got {latency_ticks}")
        self.latency_ticks = latency_ticks
        self.shared = SharedObjects()  # the tick's side; the worker has its own, as in a process
        self.worker = PlanWorker(SharedObjects(), delay_s=delay_s)
        self._inbox: list[tuple[int, bytes]] = []  # (tick sent, message pickled as for a process)
        self._results: list[tuple[int, PlanResult]] = []  # (tick due, result)
        self._tick = 0

    def send(self, message: Message) -> None:
        self._inbox.append((self._tick, _encode(self.shared, message)))

    def poll(self) -> list[PlanResult]:
        """Called once per tick: plans what is due, returns the results due now."""
        due = self._tick - self.latency_ticks
        ready = [m for k, m in self._inbox if k <= due]
        if ready:
            self._inbox = [(k, m) for k, m in self._inbox if k > due]
            for data in ready:
                self.worker.apply(self.worker.shared.loads(data))
        if ready:
            self._results += [(self._tick, r) for r in self.worker.plan()]
        out = [r for k, r in self._results if k <= self._tick]
        self._results = [(k, r) for k, r in self._results if k > self._tick]
        self._tick += 1
        return out

    @property
    def failed(self) -> bool:
        """Never: it plans in the caller's process."""
        return False

    @property
    def ready(self) -> bool:
        """Always: it plans in the caller's process."""
        return True

    def close(self) -> None:
        self._inbox.clear()


def worker_main(conn: Connection, delay_s: float) -> None:
    """The worker process: apply every message waiting, plan, send the results; until the stop message
    (``b""``) or the tick's end of the pipe closes (the backend died)."""
    os.nice(WORKER_NICENESS)
    worker = PlanWorker(SharedObjects(), delay_s=delay_s)
    try:
        conn.send_bytes(READY)  # imported: plans from now on come within their planning time
        while True:
            batch = [conn.recv_bytes()]
            while conn.poll():
                batch.append(conn.recv_bytes())
            for data in batch:
                if data == STOP:
                    return
                worker.apply(worker.shared.loads(data))
            for result in worker.plan():  # (stale by the time it arrives, perhaps: the tick decides)
                conn.send_bytes(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
    except (EOFError, OSError):
        return
    finally:
        conn.close()


class ProcessRunner:
    """Plans in a spawned worker process, concurrently with the tick (the real-time backend).

    Neither ``send`` nor ``poll`` blocks: messages (pickled by the caller, a few hundred bytes; a terrain
    map's grid once) go to the pipe from a sender thread, so a worker that is busy, or still importing
    after the start (seconds on a loaded machine: see :meth:`wait_ready`), never holds up the tick; until
    its first plans the tick holds the stance."""

    def __init__(self, delay_s: float = 0.0, started: PlannerProcess | None = None) -> None:
        """``started``: a worker already started (backend.control.plan_process), else one is spawned now."""
        self.shared = SharedObjects()
        started = started or start_planner_process(delay_s)
        self._conn, self._process = started.conn, started.process
        # the tick's look at the pipe: a poll object made once (Connection.poll(0) builds a selector each call)
        self._poller = select.poll()
        self._poller.register(self._conn.fileno(), select.POLLIN)
        self._closed = False
        self._results: list[PlanResult] = []
        self._ready = threading.Event()
        self._outbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._sender = threading.Thread(target=self._send_loop, name="planner-sender", daemon=True)
        self._sender.start()

    def _send_loop(self) -> None:
        while True:
            data = self._outbox.get()
            try:
                self._conn.send_bytes(data)
            except OSError:  # the worker died (poll says so too)
                return
            if data == STOP:
                return

    def wait_ready(self, timeout_s: float = WORKER_START_S) -> bool:
        """Wait until the worker has imported the planner, so that plans are not late for the start (the
        backend waits before it goes online; its command starts the worker first, backend.control.plan_process)."""
        deadline = time.monotonic() + timeout_s
        while not self._ready.is_set() and not self.failed and time.monotonic() < deadline:
            self._results.extend(self._receive(0.05))
        return self._ready.is_set()

    def send(self, message: Message) -> None:
        if not self._closed:
            self._outbox.put(_encode(self.shared, message))

    def _receive(self, timeout_s: float = 0.0) -> list[PlanResult]:
        out: list[PlanResult] = []
        try:
            while not self._closed and (self._conn.poll(timeout_s) if timeout_s > 0.0 else self._poller.poll(0)):
                timeout_s = 0.0
                data = self._conn.recv_bytes()
                if data == READY:
                    self._ready.set()
                else:
                    out.append(pickle.loads(data))
        except (EOFError, OSError):  # the worker died: no plan comes, the tick holds the stance
            self._closed = True
        return out

    def poll(self) -> list[PlanResult]:
        out, self._results = self._results + self._receive(), []
        return out

    @property
    def ready(self) -> bool:
        """The worker has imported the planner: from now on its plans come within their planning time."""
        return self._ready.is_set()

    @property
    def alive(self) -> bool:
        return self._process.is_alive()

    @property
    def failed(self) -> bool:
        """The worker is gone (died or closed): no plan will come."""
        return self._closed or not self._process.is_alive()

    def close(self) -> None:
        """Stop the worker (it finishes the plan it is on) and wait for it; one still importing is
        terminated at once (it holds nothing)."""
        if not self._closed and not self._ready.is_set():
            self._receive()  # perhaps it is ready by now
        if not self._ready.is_set():
            self._process.terminate()
        self._outbox.put(STOP)  # (also ends the sender thread)
        self._closed = True
        self._sender.join(WORKER_JOIN_S)
        self._process.join(WORKER_JOIN_S)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(WORKER_JOIN_S)
        self._conn.close()


Runner = SyncRunner | ProcessRunner
RunnerFactory = Callable[[], Runner]
