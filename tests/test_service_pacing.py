"""The loop's clock: a stall's time is dropped, never simulated in a burst, and slow running is reported.

The pacer's logic runs on a scripted clock (every tick's cost and the stall are exact); the stall itself is
then caused for real: a walking backend process stopped with SIGSTOP for 3 s and continued."""

from __future__ import annotations

import os
import signal
import threading
import time

from backend.service.pacing import MAX_LAG_S, Pacer
from backend.wire.client import RobotClient
from backend.wire.link import LinkOptions
from tests.procs import backend, free_port, wait_online

DT = 0.002


class ScriptedClock:
    """Wall time that moves only when a tick costs time or the pacer sleeps."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0.0
        self.now += seconds


def _run(pacer: Pacer, clock: ScriptedClock, sim_s: float, ticks: int, cost_s: float) -> tuple[float, list]:
    events = []
    for _ in range(ticks):
        clock.now += cost_s
        sim_s += DT
        events += pacer.after_tick(sim_s)
    return sim_s, events


def test_pacer_keeps_real_time_when_the_tick_is_cheap():
    clock = ScriptedClock()
    pacer = Pacer(DT, 1.0, clock=clock, sleep=clock.sleep)
    pacer.start(0.0)
    wall0 = clock.now
    sim_s, events = _run(pacer, clock, 0.0, 1000, 0.0005)
    assert abs((clock.now - wall0) - sim_s) < 1e-9  # every tick slept to its due time
    assert pacer.deadline_misses == 0 and pacer.late_fraction == 0.0 and not pacer.slow and events == []
    assert abs(pacer.real_time_factor - 1.0) < 1e-6


def test_pacer_drops_a_stall_and_simulates_no_burst_after_it():
    clock = ScriptedClock()
    pacer = Pacer(DT, 1.0, clock=clock, sleep=clock.sleep)
    pacer.start(0.0)
    sim_s, _ = _run(pacer, clock, 0.0, 500, 0.0005)
    clock.now += 3.0  # SIGSTOP 3 s during a tick
    resumed_wall, resumed_sim = clock.now, sim_s
    sim_s, events = _run(pacer, clock, sim_s, 250, 0.0005)
    # 0.5 s of wall time after the stall holds 0.5 s of simulated time, not the 3 s missed
    assert abs((clock.now - resumed_wall) - (sim_s - resumed_sim)) < DT + 1e-9
    assert pacer.deadline_misses == 1
    assert 2.99 < pacer.dropped_s < 3.01
    kinds = [e.kind for e in events]
    assert kinds[0] == "overrun" and "3.00 s of simulated time dropped" in events[0].message
    assert kinds == ["overrun"] and not pacer.slow  # one stall, one event: the loop ran at real time around it


def test_pacer_reports_an_overloaded_loop_once_and_its_recovery():
    clock = ScriptedClock()
    pacer = Pacer(DT, 1.0, clock=clock, sleep=clock.sleep)
    pacer.start(0.0)
    sim_s, events = _run(pacer, clock, 0.0, 2000, 0.0025)  # each tick costs 1.25 periods: 0.8x real time
    assert pacer.slow and [e.kind for e in events].count("slow") == 1
    assert 0.79 < pacer.real_time_factor < 0.81 and pacer.late_fraction > 0.9
    # the lag never builds past MAX_LAG_S: it is dropped (reported at most every few seconds), not caught up
    assert pacer.dropped_s > 0.0 and [e.kind for e in events].count("overrun") <= 2
    _, events = _run(pacer, clock, sim_s, 1000, 0.0005)
    assert not pacer.slow and [e.kind for e in events if e.kind != "overrun"] == ["real_time"]
    assert pacer.deadline_misses > 0


def test_pacer_without_speed_never_sleeps_nor_is_late():
    clock = ScriptedClock()
    pacer = Pacer(DT, None, clock=clock, sleep=lambda s: (_ for _ in ()).throw(AssertionError("slept")))
    pacer.start(0.0)
    _, events = _run(pacer, clock, 0.0, 500, 0.0001)
    assert pacer.deadline_misses == 0 and events == [] and abs(pacer.real_time_factor - 20.0) < 1e-6


def test_a_stopped_backend_does_not_make_up_the_stopped_time_when_continued():
    """SIGSTOP 3 s while walking: in the next 0.5 s of wall time the simulation advances no more than 0.5 s (its
    robot walks no further than 0.5 s of walking allows), and state and events say the time was dropped."""
    port = free_port()
    arrivals: list[tuple[float, float, list[float]]] = []
    lock = threading.Lock()

    def on_state(state: dict) -> None:
        with lock:
            arrivals.append((time.monotonic(), state["t_s"], state["body"]["pos_m"][:2]))

    link = LinkOptions(connect=(f"tcp/127.0.0.1:{port}",))
    with (
        backend(port, "--rate", "100", "--deadman", "30") as proc,
        RobotClient(link, "hexapod", operator="op-pace", on_state=on_state) as robot,
    ):
        wait_online(robot, proc)
        robot.send("lease", action="acquire")
        robot.drive(vx_mps=0.15)
        assert robot.wait_for(lambda c: c.state["speed_mps"] > 0.05, 30.0), robot.state
        os.kill(proc.proc.pid, signal.SIGSTOP)
        time.sleep(3.0)
        os.kill(proc.proc.pid, signal.SIGCONT)
        resumed = time.monotonic()
        time.sleep(1.5)
        with lock:
            after = [a for a in arrivals if a[0] > resumed + 0.02]  # states sent after the continue
        assert robot.wait_for(lambda c: c.state["dropped_s"] > 2.5, 5.0), robot.state
        assert any(e["kind"] == "overrun" for e in robot.events())
        robot.drive()
    first, window = after[0], [a for a in after if a[0] <= after[0][0] + 0.5]
    last = window[-1]
    sim_advance, wall = last[1] - first[1], last[0] - first[0]
    walked = ((last[2][0] - first[2][0]) ** 2 + (last[2][1] - first[2][1]) ** 2) ** 0.5
    print(f"after SIGCONT: {sim_advance:.3f} s simulated in {wall:.3f} s of wall time, walked {walked * 1000:.0f} mm")
    assert sim_advance <= wall + MAX_LAG_S + 0.02
    assert walked <= 0.15 * 0.5 + 0.05  # a burst of the 3 s missed would walk ~0.45 m


def test_the_console_status_warns_while_the_backend_runs_slow():
    from console.panels import status_markdown

    state = {
        "stability": {"margin": 0.2, "margin_predicted": 0.2},
        "rtf": 0.62,
        "lease_holder": None,
        "gait": "tripod",
        "body": {"pos_m": [0.0, 0.0, 0.8]},
        "estop": False,
        "t_s": 12.0,
        "speed_mps": 0.0,
        "slow": True,
        "late_ticks": 0.41,
    }
    assert "SLOW: 41 % of ticks late" in status_markdown(state, True, 0.0)
    assert "SLOW" not in status_markdown({**state, "slow": False, "rtf": 1.0}, True, 0.0)
