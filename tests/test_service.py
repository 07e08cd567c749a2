"""The backend service over real Zenoh on loopback: a real backend process, real client sessions."""

import json
import time

import numpy as np
import pytest

from backend.wire import protocol
from backend.wire.protocol import ProtocolError
from tests.procs import backend, client, free_port, wait_online, wait_until

RATE_HZ = 50.0


@pytest.fixture(scope="module")
def robot():
    port = free_port()
    with backend(port, "--rate", str(RATE_HZ), "--lease-timeout", "1.5") as proc, client(port, operator="op-a") as r:
        wait_online(r, proc)
        r.test_port = port  # for second clients on the same backend
        yield r


def _reset(robot):
    since = robot.events_received
    robot.send("reset")
    assert robot.wait_for(lambda c: _new_events(c, since, "reset"), 10)
    t_reset = _new_events(robot, since, "reset")[0]["t_s"]
    assert robot.wait_for(lambda c: c.state["t_s"] > t_reset + 0.1, 10)
    assert not robot.state["estop"] and robot.state["gait"] == "tripod"


def _new_events(robot, since, kind=None):
    return [e for e in robot.events_after(since) if kind is None or e["kind"] == kind]


def test_service_state_arrives_at_the_configured_rate(robot):
    n0, t0 = robot.states_received, time.monotonic()
    time.sleep(3.0)
    rate = (robot.states_received - n0) / (time.monotonic() - t0)
    assert 0.8 * RATE_HZ < rate < 1.05 * RATE_HZ  # publishing is paced by wall-clock; a loaded CI machine lags
    state = robot.state
    assert state["v"] == protocol.PROTOCOL_VERSION and state["robot_id"] == "hexapod" and state["gait"] == "tripod"
    assert state["body"]["pos_m"][2] == pytest.approx(0.819, abs=0.005)
    assert len(state["legs"]) == 6 and all(leg["contact"] for leg in state["legs"])
    assert sum(leg["force_n"][2] for leg in state["legs"]) == pytest.approx(1275, rel=0.1)
    assert np.asarray(state["actuators"]["length_m"]).shape == (6, 3)
    assert len(state["stability"]["support_polygon_m"]) == 6 and state["stability"]["margin"] > 0.9


def test_service_queries_answer_config_description_and_map(robot):
    config = robot.query("config")
    assert config["state_rate_hz"] == RATE_HZ and config["deadman_s"] == 0.5
    assert set(config["gaits"]) == {"tripod", "quadruped", "one-by-one", "carry-one", "carry-two", "stairs", "auto"}
    bounds = config["gait_param_bounds"]["step_period_s"]
    assert bounds["min"] < bounds["default"] < bounds["max"] and bounds["unit"] == "s"
    description = robot.query("description")
    assert len(description["links"]) == len(robot.state["links"]) == 44
    assert description["links"][0]["name"] == "torso"
    assert robot.query("map")["kind"] == "flat"


def test_service_velocity_command_moves_the_robot_and_the_deadman_stops_it(robot):
    _reset(robot)
    x0, t0 = robot.state["body"]["pos_m"][0], robot.state["t_s"]
    t_end = time.monotonic() + 6.0
    while time.monotonic() < t_end:
        robot.drive(0.15)
        time.sleep(0.1)
    assert robot.state["command"]["vx_mps"] == pytest.approx(0.15)
    walked_s = robot.state["t_s"] - t0 - 2.0  # simulated time (a loaded machine runs slower), less the first step
    assert robot.state["body"]["pos_m"][0] - x0 > max(0.05, 0.5 * 0.15 * walked_s)
    # no more commands: the deadman zeroes the request after 0.5 s and the robot halts (feet land in 0.25 s)
    zeroed = wait_until(lambda: robot.state["velocity_request"]["vx_mps"] == 0.0, 3.0)
    assert zeroed is not None and zeroed < 0.5 + 0.25
    t_zero_s = robot.state["t_s"]
    halted = wait_until(lambda: robot.state["speed_mps"] < 0.03, 3.0)
    # the halt in simulated time (a loaded machine runs the backend slower: 1.36 s of wall time seen)
    assert halted is not None and robot.state["t_s"] - t_zero_s < 0.6
    assert any("no velocity command" in e["message"] for e in robot.events()[-20:])


def test_service_zero_velocity_after_driving_halts_within_0_6_s_and_8_cm(robot):
    """A velocity going to zero from non-zero halts as the deadman does (swing feet land early). Measured on
    simulated time (3 s of driving at 0.16 m/s), so a loaded machine does not change the figures; at rest
    means the horizontal speed stays below 0.02 m/s from then on (the body sways back once as the feet land)."""
    _reset(robot)
    t_start = robot.state["t_s"]
    while robot.state["t_s"] < t_start + 3.0:
        robot.drive(0.16)
        time.sleep(0.05)
    released = robot.state
    robot.drive(0.0)
    samples = []
    assert robot.wait_for(lambda c: samples.append(c.state) or c.state["t_s"] > released["t_s"] + 1.5, 15.0)
    moving = [s["t_s"] for s in samples if s["speed_mps"] >= 0.02]
    settle_s = (max(moving) if moving else released["t_s"]) - released["t_s"]
    coast_m = float(np.hypot(*np.subtract(samples[-1]["body"]["pos_m"][:2], released["body"]["pos_m"][:2])))
    print(f"released at {released['speed_mps']:.3f} m/s: below 0.02 m/s {settle_s:.2f} s later, "
          f"coast {coast_m * 100:.1f} cm")  # fmt: skip
    assert released["speed_mps"] > 0.1 and settle_s < 0.6 and coast_m < 0.08


def test_service_gait_and_params_commands_change_the_gait(robot):
    _reset(robot)
    robot.send("gait", gait="quadruped")
    assert robot.wait_for(lambda c: c.state["gait"] == "quadruped", 5.0)
    since = robot.events_received
    with pytest.raises(ProtocolError, match=r"step_period_s: expected `float` <= 4.0"):
        robot.send("params", step_period_s=9.0)  # beyond its bounds: refused before it leaves
    robot.send_raw("params", b'{"step_period_s": 9.0}')  # and by the backend when sent anyway
    assert robot.wait_for(lambda c: _new_events(c, since, "refused"), 3.0)
    assert "step_period_s" in _new_events(robot, since, "refused")[0]["message"]
    robot.send("params", step_period_s=2.0)
    assert robot.wait_for(lambda c: _new_events(c, since, "params"), 3.0)
    robot.send("gait", gait="tripod")
    assert robot.wait_for(lambda c: c.state["gait"] == "tripod", 5.0)


def test_service_carrying_gait_asked_for_while_walking_is_refused_with_the_reason(robot):
    """End to end over Zenoh: the controller's take-up check (backend.control.carry.carry_refusal) answers
    a ``cmd/gait`` for a carrying gait with a ``refused`` event naming why, and the gait stays."""
    _reset(robot)
    for _ in range(15):
        robot.drive(0.15)
        time.sleep(0.1)
    since = robot.events_received
    robot.send("gait", gait="carry-two")
    assert robot.wait_for(lambda c: _new_events(c, since, "refused"), 5.0)
    message = _new_events(robot, since, "refused")[0]["message"]
    assert "carry-two" in message and "moving" in message and "stop first" in message, message
    robot.drive(0.15)
    time.sleep(0.5)
    assert robot.state["gait"] == "tripod" and robot.state["operator_gait"] == "tripod"


def test_service_push_shows_in_the_margin(robot):
    _reset(robot)
    margins = []
    robot.send("push", force_n=[0.0, 450.0, 0.0], duration_s=0.4, point_body_m=[0.0, 0.0, 0.09])
    t_end = time.monotonic() + 1.5
    while time.monotonic() < t_end:
        margins.append(robot.state["stability"]["margin"])
        time.sleep(0.01)
    assert min(margins) < 0.75 < margins[0]


def test_service_estop_freezes_motion_until_reset(robot):
    _reset(robot)
    for _ in range(20):
        robot.drive(0.15)
        time.sleep(0.1)
    since = robot.events_received
    robot.send("estop")
    assert robot.wait_for(lambda c: c.state["estop"], 3.0)
    time.sleep(0.3)
    x0 = robot.state["body"]["pos_m"][0]
    for _ in range(10):
        robot.drive(0.15)
        time.sleep(0.1)
    assert abs(robot.state["body"]["pos_m"][0] - x0) < 0.01
    refused = _new_events(robot, since, "refused")
    assert refused and "e-stop" in refused[0]["message"]
    _reset(robot)
    assert not robot.state["estop"]


def test_service_one_operator_holds_the_lease_and_it_lapses(robot):
    _reset(robot)
    with client(robot.test_port, operator="op-b") as other:
        assert other.wait_for(lambda c: c.state is not None, 20)
        robot.send("lease", action="acquire")
        assert other.wait_for(lambda c: c.state["lease_holder"] == "op-a", 3.0)
        since = other.events_received
        other.send("gait", gait="one-by-one")
        assert other.wait_for(lambda c: _new_events(c, since, "refused"), 3.0)
        assert "held by 'op-a'" in _new_events(other, since, "refused")[0]["message"]
        assert other.state["gait"] == "tripod"
        # op-a goes silent: the lease lapses after 1.5 s and op-b may take control
        assert other.wait_for(lambda c: c.state["lease_holder"] is None, 4.0)
        other.send("gait", gait="quadruped")
        assert other.wait_for(lambda c: c.state["gait"] == "quadruped" and c.state["lease_holder"] == "op-b", 5.0)
        other.send("lease", action="release")
        assert other.wait_for(lambda c: c.state["lease_holder"] is None, 3.0)


GARBAGE = [
    b"",
    b"\x00\xff\xfe garbage",
    b"{",
    b"[1, 2, 3]",
    b'{"vx_mps": "fast"}',
    b'{"vx_mps": NaN}',
    b'{"vx_mps": 1e308}',
    b'{"vx_mps": 50}',
    b'{"gait": "flying"}',
    b'{"force_n": [1e9, 0, 0], "duration_s": 0.3}',
    b'{"force_n": [0, 100, 0], "duration_s": -1}',
    b'{"step_period_s": "slow"}',
    b'{"x_m": Infinity}',
    b'{"action": 42}',
    b'{"path": ""}',
    json.dumps({"vx_mps": 0.1, "pad": "x" * 20000}).encode(),
]


def test_service_refuses_garbage_on_every_command_key_and_keeps_running(robot, rng):
    _reset(robot)
    state0 = robot.state
    since = robot.events_received
    n0 = robot.states_received
    t0 = time.monotonic()
    sent = 0
    for name in ("velocity", "gait", "params", "push", "reset", "lease", "terrain"):
        for payload in [*GARBAGE, rng.integers(0, 256, 64, dtype=np.uint8).tobytes()]:
            if payload == b"" and name in ("velocity", "reset", "lease"):
                continue  # an empty velocity / reset / lease is a valid command (from the lease holder)
            robot.send_raw(name, payload)
            sent += 1
            time.sleep(0.01)  # zenoh passes one put per key per 0.5 ms from a session (backend.service.backend)
    robot.send_raw("estop", b"{not json")
    sent += 1
    # a sender's first refusals in a second are events of their own, the rest come as one summary with a count;
    # zenoh's ingress rate limit drops same-key puts it processes within 0.5 ms of each other (a backlog on a
    # busy machine: 2 of 118 once), unseen, so a few may never reach the backend
    refused = lambda c: sum(e.get("count", 1) for e in _new_events(c, since, "refused"))  # noqa: E731
    assert robot.wait_for(lambda c: refused(c) >= 0.9 * sent, 10.0), f"{refused(robot)} refusals for {sent} sent"
    assert len(_new_events(robot, since, "refused")) < 10 * (time.monotonic() - t0)  # under 10 a second
    for event in _new_events(robot, since, "refused"):
        assert event["message"] and event["command"]
    time.sleep(1.0)
    elapsed = time.monotonic() - t0
    rate = (robot.states_received - n0) / elapsed
    assert rate > 0.6 * RATE_HZ
    state = robot.state
    assert state["t_s"] - state0["t_s"] > 0.2 * elapsed  # the loop kept ticking (speed 1; 0.44x on a saturated machine)
    assert state["gait"] == state0["gait"] and not state["estop"]
    assert np.allclose(state["body"]["pos_m"], state0["body"]["pos_m"], atol=0.005)
    command = state["command"]
    assert (command["vx_mps"], command["vy_mps"], command["yaw_rate_rad_s"]) == (0.0, 0.0, 0.0)
