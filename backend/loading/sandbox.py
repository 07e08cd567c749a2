"""Untrusted terrain files parsed in a spawned child process with memory, CPU and wall-clock limits.

:class:`SandboxedLoader` wraps any :data:`~backend.loading.worker.GroundLoader`
(``(bytes, filename, roi_m, progress=callback) -> GroundGrid``, ValueError saying
why) and is one itself: each call sends the file and the ROI to a child process
(multiprocessing *spawn* context, nothing inherited but the loader's import path),
relays the loader's progress stages, and returns the child's picklable result or
raises its ValueError as raised (a NoPlaceToStandError keeps its overview).
The child sets, after its imports and before it reads a
byte of the file:

- ``RLIMIT_AS``: its address space at that point plus ``memory_bytes``, so a
  parser that allocates beyond it gets ``MemoryError`` (Python, numpy) or
  aborts (a Rust allocation failure);
- ``RLIMIT_CPU``: ``cpu_s`` seconds of CPU for the job (the kernel kills it
  with SIGXCPU beyond);
- ``RLIMIT_CORE`` 0: a crash leaves no core file.

The parent waits at most ``wall_s`` (a child blocked or swapping is killed).
Whatever happens in the child (an exception, a Rust panic, an abort, a kill)
the call ends with the result or one ``ValueError`` naming the file and what
went wrong, and the next call works: a child that died or overran is
replaced. A child serves one job at a time and at most ``jobs_per_child``
jobs (the heap of a parse that ran near its limit is not reused). The next
child is started as soon as one is used up, so a job normally finds a warm
child (its imports done); the spawn cost is in docs/performance.md.

:meth:`close` kills the child at once, also from another thread while a call
waits on it (the call then raises ``ValueError``); calls after ``close`` are
refused.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import multiprocessing.connection
import multiprocessing.reduction
import os
import pickle
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

MIB = 1024 * 1024
SPAWN_TIMEOUT_S = 60.0  # a fresh child imports numpy, scipy and the readers on a loaded 2-core machine
KILL_GRACE_S = 2.0


@dataclass(frozen=True, kw_only=True)
class SandboxLimits:
    """Limits of one parse in the child."""

    memory_bytes: int = 1024 * MIB  # address space the parse may add to the child's (after its imports)
    cpu_s: int = 60  # CPU seconds per job (RLIMIT_CPU)
    wall_s: float = 90.0  # wall-clock seconds per job, measured by the parent
    jobs_per_child: int = 256
    warm_modules: tuple[str, ...] = ("laspy", "lazrs", "trimesh", "pypcd4")  # imported before the limits

    def __post_init__(self) -> None:
        if not 16 * MIB <= self.memory_bytes <= 64 * 1024 * MIB:
            raise ValueError(f"memory_bytes must be in [16 MiB, 64 GiB], got {self.memory_bytes}")
        if not 1 <= self.cpu_s <= 3600:
            raise ValueError(f"cpu_s must be in [1, 3600], got {self.cpu_s}")
        if not 0.1 <= self.wall_s <= 3600.0:
            raise ValueError(f"wall_s must be in [0.1, 3600], got {self.wall_s}")
        if self.jobs_per_child < 1:
            raise ValueError(f"jobs_per_child must be at least 1, got {self.jobs_per_child}")


Loader = Callable[..., Any]  # (bytes, filename, roi_m, progress=callback(stage)): a GroundLoader


class SandboxedLoader:
    """``loader(data, filename)`` run in a spawned, resource-limited child; see the module docstring."""

    takes_buffers = True  # ``data`` may be any bytes-like object (an upload in parts is an mmap): it crosses whole

    def __init__(self, loader: Loader, limits: SandboxLimits | None = None) -> None:
        self._loader = loader
        self.limits = limits or SandboxLimits()
        self._ctx = multiprocessing.get_context("spawn")
        self._lock = threading.Lock()  # one job at a time; guards _child
        self._child: _Child | None = None  # the warm child waiting for the next job
        self._running: _Child | None = None  # the child parsing now
        self._closed = False
        self.spawns = 0
        self.last_spawn_s: float | None = None  # wall time from start to the child's "ready"
        self._spawn_next()

    def __call__(
        self,
        data: bytes,
        filename: str,
        roi_m: tuple[float, float, float, float] | None = None,
        progress: Callable[[str], None] | None = None,
    ) -> Any:
        """The loader's result for ``data``, parsed in the child; its progress stages relayed to ``progress``;
        its refusal (a ValueError, with whatever it carries) raised here."""
        with self._lock:
            if self._closed:
                raise ValueError(f"{filename}: terrain loading is shut down")
            child = self._child or self._spawn()
            self._child = None
            try:
                return self._run(child, data, filename, roi_m, progress or (lambda stage: None))
            finally:
                child.jobs += 1
                if child.alive() and child.jobs < self.limits.jobs_per_child and not self._closed:
                    self._child = child
                else:
                    child.kill()
                    if not self._closed:
                        self._spawn_next()

    def close(self) -> None:
        """Kill the child (idempotent, any thread); a call in progress raises ValueError."""
        self._closed = True
        for child in (self._child, self._running):
            if child is not None:
                child.kill()

    # ---------------------------------------------------------------- internals

    def _spawn_next(self) -> None:
        """Start the next child now, so it has done its imports when a job comes."""
        self._child = self._spawn()

    def _spawn(self) -> _Child:
        parent, child_end = self._ctx.Pipe(duplex=True)
        process = self._ctx.Process(
            target=_child_main, args=(child_end, self._loader, self.limits), name="terrain-sandbox", daemon=True
        )
        process.start()
        child_end.close()
        self.spawns += 1
        return _Child(process, parent, time.monotonic())

    def _run(self, child: _Child, data: bytes, filename: str, roi_m, progress: Callable[[str], None]) -> Any:
        self._running = child
        try:
            if not child.wait_ready(SPAWN_TIMEOUT_S):
                raise ValueError(f"{filename}: the terrain parser did not start ({child.describe_exit()})")
            if self.last_spawn_s is None or child.ready_s is not None:
                self.last_spawn_s = child.ready_s
            try:
                child.conn.send((filename, roi_m))
                send_blob(child.conn, data)
            except (OSError, ValueError):
                raise ValueError(f"{filename}: the terrain parser died ({child.describe_exit()})") from None
            deadline = time.monotonic() + self.limits.wall_s
            try:
                while True:  # stages, then the outcome
                    if not child.conn.poll(max(0.0, deadline - time.monotonic())):
                        child.kill()
                        raise ValueError(f"{filename}: parsing took longer than {self.limits.wall_s:g} s: stopped")
                    status, value = child.conn.recv()
                    if status != "stage":
                        break
                    progress(str(value))
                if status in ("ok", "refused"):
                    value = pickle.loads(recv_blob(child.conn))
            except (EOFError, OSError):
                child.kill()
                raise ValueError(f"{filename}: {child.describe_exit()} while parsing") from None
        finally:
            self._running = None
        if status == "ok":
            return value
        if status == "refused":  # the loader's own ValueError, as it raised it (a NoPlaceToStandError's overview)
            raise value
        if status == "crashed":
            child.kill()  # it exits by itself; not to be reused meanwhile
        raise ValueError(value if filename in value else f"{filename}: {value}")


class _Child:
    """One spawned child process and the parent's end of its pipe."""

    def __init__(self, process: Any, conn: multiprocessing.connection.Connection, started_s: float) -> None:
        self.process, self.conn, self.started_s = process, conn, started_s
        self.jobs = 0
        self.ready_s: float | None = None

    def wait_ready(self, timeout_s: float) -> bool:
        if self.ready_s is not None:
            return True
        try:
            if self.conn.poll(timeout_s) and self.conn.recv() == "ready":
                self.ready_s = time.monotonic() - self.started_s
                return True
        except (EOFError, OSError):
            pass
        self.kill()
        return False

    def alive(self) -> bool:
        return self.process.is_alive()

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(KILL_GRACE_S)
        with contextlib.suppress(OSError):
            self.conn.close()

    def describe_exit(self) -> str:
        """What ended the child, in words: the parser crashed, ran out of CPU time, was stopped."""
        self.process.join(KILL_GRACE_S)
        code = self.process.exitcode
        if code is None:
            return "the terrain parser stopped answering"
        if code == -signal.SIGXCPU:
            return "the parser ran out of its CPU time"
        if code == -signal.SIGKILL:
            return "the parser was stopped (killed: out of memory, time or shut down)"
        if code < 0:
            return f"the parser crashed (signal {signal.Signals(-code).name})"
        return f"the parser crashed (exit code {code})"


# ---------------------------------------------------------------- file and result transfer


def send_blob(conn: multiprocessing.connection.Connection, data: bytes | bytearray | memoryview) -> None:
    """Hand ``data`` to the other end in a memfd: one write and one read, whatever the size. (Through the pipe
    itself a 200 MB file takes ~3,000 64 KB writes, each waiting for the GIL behind the control loop: ~5 s.)"""
    fd = os.memfd_create("hexapod-terrain", os.MFD_CLOEXEC)
    try:
        view, done = memoryview(data).cast("B"), 0
        while done < len(view):
            done += os.write(fd, view[done:])
        conn.send(len(view))
        multiprocessing.reduction.send_handle(conn, fd, 0)  # the pid is only used on Windows
    finally:
        os.close(fd)


def recv_blob(conn: multiprocessing.connection.Connection) -> bytes:
    """The bytes :func:`send_blob` sent."""
    size = conn.recv()
    fd = multiprocessing.reduction.recv_handle(conn)
    try:
        data = os.pread(fd, size, 0)
        if len(data) != size:
            raise OSError(f"short read of a {size} byte transfer")
        return data
    finally:
        os.close(fd)


# ---------------------------------------------------------------- the child


def _limit_resources(limits: SandboxLimits) -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    address_space = _vm_size_bytes() + limits.memory_bytes
    resource.setrlimit(resource.RLIMIT_AS, (address_space, address_space))


def _vm_size_bytes() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize in /proc/self/status")


def _child_main(conn: multiprocessing.connection.Connection, loader: Loader, limits: SandboxLimits) -> None:
    """Serve jobs: (filename, roi) then the bytes; send ("stage", name) as the loader goes, then ("ok", result)
    or ("refused", its pickled ValueError) with the blob, or ("error" | "crashed", reason)."""
    import importlib
    import resource

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the backend, which kills us
    for name in limits.warm_modules:
        with contextlib.suppress(ImportError):
            importlib.import_module(name)
    _limit_resources(limits)
    conn.send("ready")
    while True:
        try:
            filename, roi_m = conn.recv()
            data = recv_blob(conn)
        except (EOFError, OSError):
            return
        used_s = sum(resource.getrusage(resource.RUSAGE_SELF)[:2])
        _, hard = resource.getrlimit(resource.RLIMIT_CPU)  # the soft limit only: a hard one cannot be raised again
        resource.setrlimit(resource.RLIMIT_CPU, (math.ceil(used_s) + limits.cpu_s, hard))  # whole seconds
        result = b""
        try:
            grid = loader(data, filename, roi_m, progress=lambda stage: conn.send(("stage", stage)))
            result = pickle.dumps(grid, protocol=pickle.HIGHEST_PROTOCOL)
            reply: tuple[str, Any] = ("ok", None)
        except MemoryError:
            reply = ("error", f"{filename}: needs more than the {limits.memory_bytes // MIB} MiB parse limit")
        except ValueError as err:
            try:  # as raised, with what it carries; else its text
                result, reply = pickle.dumps(err, protocol=pickle.HIGHEST_PROTOCOL), ("refused", None)
            except Exception:
                reply = ("error", str(err) or type(err).__name__)
        except BaseException as err:  # a Rust panic is a BaseException: any failure is a refusal
            reply = ("crashed", f"{filename}: the parser crashed ({type(err).__name__})")
        del data
        try:
            conn.send(reply)
            if reply[0] in ("ok", "refused"):
                send_blob(conn, result)
        except MemoryError:
            os._exit(3)
        if reply[0] == "crashed":
            return  # a parser that panicked may have left its state broken: the parent starts a fresh child
