"""A client that puts commands as fast as it can: ``python -m tests.flooder PORT SECONDS OPERATOR [COMMAND]``.

Its own process (so that the test's process keeps its GIL), at nice 10: on the 2-core test machine it stands
for a client on another machine, whose CPU is not the robot's (at nice 0 it takes a whole core from the backend;
docs/performance.md has both). Prints how many it sent and the rate."""

from __future__ import annotations

import os
import sys
import time

import zenoh

from backend.wire import protocol
from backend.wire.client import publisher_options
from backend.wire.link import LinkOptions, open_session


def flood(port: int, seconds: float, operator: str, name: str = "velocity") -> tuple[int, float]:
    keys = protocol.Keys("hexapod")
    payload = protocol.command_payload(name, operator=operator, vx_mps=0.05) if name == "velocity" else b"{}"
    with open_session(LinkOptions(mode="peer", connect=(f"tcp/127.0.0.1:{port}",))) as session:
        publisher: zenoh.Publisher = session.declare_publisher(keys.cmd(name, operator), **publisher_options(name))
        time.sleep(1.0)  # linked up
        sent, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < seconds:
            for _ in range(100):
                publisher.put(payload)
            sent += 100
        elapsed = time.monotonic() - t0
        publisher.undeclare()
    return sent, elapsed


if __name__ == "__main__":
    os.nice(10)
    n, s = flood(int(sys.argv[1]), float(sys.argv[2]), sys.argv[3], *sys.argv[4:5])
    print(f"sent {n} in {s:.2f} s: {n / s:.0f}/s", flush=True)
