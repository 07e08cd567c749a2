"""Commands under abuse, real processes on loopback: a full-speed flood from one client while another operator
e-stops; a backend frozen (SIGSTOP) while commands queue up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from backend.service.intake import IntakeConfig
from backend.wire.client import RobotClient
from backend.wire.link import LinkOptions
from tests.procs import backend, free_port, wait_online

RATE_HZ = 50.0
FLOOD_S = 10.0
ESTOPS = 20
ESTOP_WITHIN_S = 0.05  # the goal (reported)


def _client(port: int, operator: str) -> RobotClient:
    return RobotClient(LinkOptions(connect=(f"tcp/127.0.0.1:{port}",)), "hexapod", operator=operator, events_kept=5000)


@pytest.fixture(scope="module")
def served():
    port = free_port()
    with backend(port, "--rate", str(RATE_HZ)) as proc, _client(port, "op-stop") as robot:
        wait_online(robot, proc)
        yield port, proc, robot


def test_service_estops_get_through_a_full_speed_flood_from_another_client(served):
    port, _, robot = served
    robot.send("lease", action="acquire")
    assert robot.wait_for(lambda c: c.state["lease_holder"] == "op-stop", 5.0)
    flooder = subprocess.Popen(
        [sys.executable, "-m", "tests.flooder", str(port), str(FLOOD_S), "flood"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(2.0)  # the flooder has imported, linked up and is at full speed
        since, n0, t0 = robot.events_received, robot.states_received, time.monotonic()
        latencies = []
        for _ in range(ESTOPS):
            assert robot.wait_for(lambda c: not c.state["estop"], 5.0)
            sent_s = time.monotonic()
            robot.send("estop")
            took_effect = robot.wait_for(lambda c: c.state["estop"], 2.0)
            latencies.append(time.monotonic() - sent_s if took_effect else float("inf"))
            robot.send("reset")
            time.sleep(0.1)
        elapsed = time.monotonic() - t0
        rate = (robot.states_received - n0) / elapsed
        events = robot.events_after(since)
        intake = robot.state["intake"]
        out, _ = flooder.communicate(timeout=FLOOD_S + 20.0)
    finally:
        flooder.kill()
        flooder.wait()
    flood_refusals = sum(e["kind"] == "refused" and e.get("operator") == "flood" for e in events) / elapsed
    # every flood command that got past zenoh's ingress limit and the per-sender rate was refused (the lease is
    # op-stop's): as its own event or counted in a summary
    handled = sum(
        (e.get("count") or 0) if e.get("command") == "summary" else 1
        for e in events
        if e["kind"] == "refused" and e.get("operator") == "flood"
    )
    drop_reports = sum(e["kind"] == "dropped" for e in events) / elapsed
    within = sum(latency < ESTOP_WITHIN_S for latency in latencies)
    print(
        f"flooder: {out.strip()}; e-stops within {ESTOP_WITHIN_S * 1000:.0f} ms: {within}/{ESTOPS} "
        f"(max {max(latencies) * 1000:.0f} ms, median {sorted(latencies)[ESTOPS // 2] * 1000:.0f} ms); "
        f"state {rate:.1f}/s; intake {intake}; refusal events of the flooder {flood_refusals:.1f}/s, "
        f"drop reports {drop_reports:.1f}/s; flood commands handled {handled / elapsed:.1f}/s"
    )
    # timing goals (20 of 20 within 50 ms, state >= 90 %) are bench/flood.py's: here every e-stop takes effect
    # within a bound that holds on a 2-core machine shared with other suites
    assert all(latency < 0.5 for latency in latencies), latencies
    assert rate >= 0.6 * RATE_HZ
    # the flood reaches the loop at no more than the per-sender rate: zenoh's ingress limit passes ~1 put per
    # batch, up to 2,000/s (fewer than 100/s when the flooder is starved), and the intake's bucket the rest
    limits = IntakeConfig()
    # (a summary also counts the refusals of up to report_s before the window)
    assert handled <= limits.rate_per_s * (elapsed + limits.report_s) * 1.05 + limits.burst, handled / elapsed
    assert flood_refusals < 10 and drop_reports <= 1.5
    if intake["rate_limited"] > 0:  # whatever the bucket dropped is reported, naming the sender
        assert any(e["kind"] == "dropped" and "flood" in e["message"] for e in events)


def test_service_commands_queued_while_the_backend_was_frozen_do_not_move_it(served):
    port, proc, robot = served
    with _client(port, "op-late") as other:
        assert other.wait_for(lambda c: c.state is not None and c.state["lease_holder"] is None, 10.0)
        robot.send("reset")
        assert robot.wait_for(lambda c: not c.state["estop"] and c.state["speed_mps"] < 0.01, 5.0)
        before = robot.state
        stale0 = before["intake"]["stale"]
        pid = proc.proc.pid
        os.kill(pid, signal.SIGSTOP)
        try:
            other.send("lease", action="acquire")
            other.send("gait", gait="quadruped")
            t0 = time.monotonic()
            while time.monotonic() - t0 < 5.0:
                robot.drive(vx_mps=0.1)
                time.sleep(0.05)
        finally:
            os.kill(pid, signal.SIGCONT)
        time.sleep(2.0)
        after = robot.state
        moved_m = max(abs(a - b) for a, b in zip(after["body"]["pos_m"][:2], before["body"]["pos_m"][:2], strict=True))
        stale = after["intake"]["stale"] - stale0
        print(f"after a 5 s freeze: {stale} commands refused as stale, moved {moved_m * 1000:.1f} mm")
        assert after["velocity_request"]["vx_mps"] == 0.0
        assert after["lease_holder"] is None and after["gait"] == before["gait"]
        assert moved_m < 0.005
        assert stale >= 1  # (zenoh's per-sender rate limit drops most of the burst that arrives at once)
        robot.drive(vx_mps=0.1)  # a fresh command is obeyed again
        assert robot.wait_for(lambda c: c.state["velocity_request"]["vx_mps"] == 0.1, 3.0)
        robot.drive(vx_mps=0.0)
