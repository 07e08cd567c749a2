"""``hexapod demo``: a backend (a child process) and the console (this process), both on loopback."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading

from backend.wire.link import LinkOptions
from console.app import run_console

BACKEND_STOP_TIMEOUT_S = 15.0
RECORD_DIR = "out/recordings"  # the Record toggle's files


def run_demo(robot_id: str, host: str, port: int, zenoh_port: int, stop: threading.Event) -> int:
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    # A fresh interpreter, not a fork: forking after Zenoh or viser started threads hangs the child.
    args = ["backend", "--robot-id", robot_id, "--listen", endpoint, "--record-dir", RECORD_DIR]
    backend = subprocess.Popen([sys.executable, "-m", "backend.cli", *args])
    print(f"hexapod demo: backend pid {backend.pid} on {endpoint}", flush=True)
    threading.Thread(target=_stop_when_exits, args=(backend, stop), daemon=True).start()
    try:
        return run_console(LinkOptions(connect=(endpoint,)), robot_id, host, port, stop)
    finally:
        if backend.poll() is None:
            backend.send_signal(signal.SIGTERM)
            try:
                backend.wait(BACKEND_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                backend.kill()
                backend.wait()
        print(f"hexapod demo: backend exited with {backend.returncode}", flush=True)


def _stop_when_exits(backend: subprocess.Popen, stop: threading.Event) -> None:
    """A backend that dies (say its port is taken) ends the demo instead of leaving a console with no robot."""
    code = backend.wait()
    if not stop.is_set():
        print(f"hexapod demo: the backend exited ({code}); stopping the console", file=sys.stderr, flush=True)
        stop.set()
