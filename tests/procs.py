"""Test helpers: real ``hexapod`` processes (backend, router, teleop) on loopback, always cleaned up."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from backend.wire.client import RobotClient
from backend.wire.link import LinkOptions

START_TIMEOUT_S = 60.0  # importing MuJoCo and building the model on a loaded 2-core machine


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A ``hexapod`` subprocess whose output goes to a log file."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None, **popen) -> None:
        self.log_path = Path(tempfile.mkstemp(prefix="hexapod-", suffix=".log")[1])
        self._log = self.log_path.open("w")
        popen.setdefault("stdout", self._log)
        popen.setdefault("stderr", subprocess.STDOUT)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "backend.cli", *args], env={**os.environ, **(env or {})}, **popen
        )

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGTERM, then SIGKILL if it will not go; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()


@contextlib.contextmanager
def running(args: list[str], env: dict[str, str] | None = None, **popen) -> Iterator[Proc]:
    """A ``hexapod`` process for the duration of the block."""
    proc = Proc(args, env=env, **popen)
    try:
        yield proc
    finally:
        proc.stop()


def backend(port: int, *extra: str, robot_id: str = "hexapod", env: dict[str, str] | None = None):
    """A backend listening on tcp/127.0.0.1:port (a context manager)."""
    return running(["backend", "--robot-id", robot_id, "--listen", f"tcp/127.0.0.1:{port}", *extra], env=env)


def client(port: int, robot_id: str = "hexapod", **options) -> RobotClient:
    operator, on_state = options.pop("operator", None), options.pop("on_state", None)
    link = LinkOptions(connect=(f"tcp/127.0.0.1:{port}",), **options)
    return RobotClient(link, robot_id, operator=operator, on_state=on_state)


def wait_online(robot: RobotClient, proc: Proc | None = None, timeout_s: float = START_TIMEOUT_S) -> None:
    """Until the backend's token and first state arrive; fails with the backend's log."""
    ok = robot.wait_for(lambda c: c.online and c.state is not None, timeout_s)
    if not ok:
        log = proc.log() if proc is not None else ""
        raise AssertionError(f"backend not online within {timeout_s} s\n{log}")


def wait_listening(port: int, timeout_s: float = START_TIMEOUT_S) -> bool:
    """Until something accepts TCP connections on 127.0.0.1:``port`` (a router that has started)."""

    def accepts() -> bool:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            return True
        except OSError:
            return False

    return wait_until(accepts, timeout_s, poll_s=0.1) is not None


def wait_until(predicate, timeout_s: float, poll_s: float = 0.02) -> float | None:
    """Seconds until ``predicate()`` held, or None after the timeout."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if predicate():
            return time.monotonic() - t0
        time.sleep(poll_s)
    return None
