"""The console's loop outlives an exception in one of its steps: one line in the log, and the next tick runs."""

from __future__ import annotations

import logging
import threading
import time

from backend.wire.link import LinkOptions
from console.app import Console
from tests.procs import free_port, wait_until


def test_console_loop_logs_a_fault_once_and_carries_on(caplog):
    nobody = f"tcp/127.0.0.1:{free_port()}"  # no backend: the loop still updates its status
    with Console(LinkOptions(connect=(nobody,)), port=free_port()) as console:
        real_update, calls = console._update_status, []

        def failing_update(*args) -> None:
            calls.append(time.monotonic())
            if len(calls) <= 3:
                raise RuntimeError("deque mutated during iteration")
            real_update(*args)

        console._update_status = failing_update
        stop = threading.Event()
        loop = threading.Thread(target=console.run, args=(stop,), name="console-loop")
        with caplog.at_level(logging.ERROR, logger="console.app"):
            loop.start()
            try:
                assert wait_until(lambda: len(calls) >= 5, 20.0) is not None, calls
                assert loop.is_alive()
            finally:
                stop.set()
                loop.join(10.0)
    assert not loop.is_alive()
    assert console.loop_faults == 3
    lines = [r.getMessage() for r in caplog.records if "console loop" in r.getMessage()]
    assert lines == ["console loop: RuntimeError: deque mutated during iteration (the loop carries on)"]
