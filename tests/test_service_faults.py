"""Faults with real processes on loopback: a backend killed and restarted, a teleop killed while
driving, two robots on one network."""

import os
import pty
import time

from tests.procs import Proc, backend, client, free_port, running, wait_online, wait_until


def test_service_clients_see_a_killed_backend_go_offline_and_resume_when_it_returns():
    port = free_port()
    with client(port, operator="watcher") as robot:  # the client starts first and keeps trying
        with backend(port) as proc:
            wait_online(robot, proc)
            proc.kill()
            gone = wait_until(lambda: not robot.online, 10.0)
            assert gone is not None, "liveliness did not report the killed backend"
        seq_before = robot.states_received
        with backend(port) as proc:
            wait_online(robot, proc)  # same client session, no restart
            assert robot.wait_for(lambda c: c.states_received > seq_before + 10, 20.0)
            assert robot.online
            robot.send("gait", gait="quadruped")
            assert robot.wait_for(lambda c: c.state["gait"] == "quadruped", 10.0)
    print(f"offline seen {gone:.2f} s after kill -9")


def test_service_two_robots_on_one_network_do_not_cross_talk():
    port = free_port()
    router = f"tcp/127.0.0.1:{port}"
    with (
        running(["router", "--listen", router]),
        running(["backend", "--robot-id", "alpha", "--mode", "client", "--connect", router]) as proc_a,
        running(["backend", "--robot-id", "bravo", "--mode", "client", "--connect", router]) as proc_b,
    ):
        time.sleep(1.0)  # the router is up before the clients try it
        with client(port, robot_id="alpha") as alpha, client(port, robot_id="bravo") as bravo:
            wait_online(alpha, proc_a)
            wait_online(bravo, proc_b)
            assert alpha.state["robot_id"] == "alpha" and bravo.state["robot_id"] == "bravo"
            alpha.send("gait", gait="one-by-one")
            # (the gait changes at the first step its planner process plans: seconds after the start on a
            # loaded machine, while that process imports)
            assert alpha.wait_for(lambda c: c.state["gait"] == "one-by-one", 30.0)
            time.sleep(1.0)
            assert bravo.state["gait"] == "tripod"
            assert all(e.get("operator") != alpha.operator for e in bravo.events())
            assert alpha.state_age_s < 1.0 and bravo.state_age_s < 1.0


def test_teleop_killed_while_driving_the_robot_stops_within_the_deadman_time():
    port = free_port()
    seen = []  # (simulated time, requested vx, speed) of every state the observer got
    record = lambda st: seen.append((st["t_s"], st["velocity_request"]["vx_mps"], st["speed_mps"]))  # noqa: E731
    with backend(port) as proc, client(port, operator="observer", on_state=record) as robot:
        wait_online(robot, proc)
        master, slave = pty.openpty()
        teleop = Proc(["teleop", "--connect", f"tcp/127.0.0.1:{port}"], stdin=slave, stdout=slave, stderr=slave)
        try:
            assert robot.wait_for(lambda c: c.state.get("lease_holder") is None, 5.0)
            time.sleep(3.0)  # the teleop process imports and connects
            os.write(master, b"wwwww")  # 5 x 0.02 = 0.10 m/s forward
            moving = robot.wait_for(lambda c: c.state["velocity_request"]["vx_mps"] > 0.09, 20.0)
            assert moving, os.read(master, 10000).decode(errors="replace")
            assert robot.state["lease_holder"].startswith("teleop-")
            x0 = robot.state["body"]["pos_m"][0]
            assert robot.wait_for(lambda c: c.state["body"]["pos_m"][0] > x0 + 0.05, 20.0)
            teleop.kill()
            t_kill = time.monotonic()
            assert robot.wait_for(lambda c: c.state["velocity_request"]["vx_mps"] == 0.0, 3.0)
            zeroed = time.monotonic() - t_kill
            assert robot.wait_for(lambda c: c.state["speed_mps"] < 0.03, 3.0)
            halted = time.monotonic() - t_kill
        finally:
            teleop.stop()
            os.close(master)
            os.close(slave)
        # simulated, from the states' own stamps: neither the backend's pace nor this observer's lag counts
        states = list(seen)
        last_driven = max(i for i, (_, vx, _) in enumerate(states) if vx > 0.09)
        t_zero_s = states[last_driven + 1][0]  # the first state that shows the deadman's zero
        halt_s = next(t for t, _, speed in states[last_driven + 1 :] if speed < 0.03) - t_zero_s
        assert zeroed < 0.5 + 0.2  # deadman 0.5 s after the last 10 Hz command
        assert halt_s < 0.6
        print(f"velocity zeroed {zeroed:.2f} s, body at rest {halted:.2f} s after kill -9 ({halt_s:.2f} s simulated)")
