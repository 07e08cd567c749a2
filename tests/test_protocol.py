"""The wire protocol: keys, command parsing, and refusal of every kind of garbage (no Zenoh needed)."""

import json
import math

import numpy as np
import pytest

from backend.control.gaits import Gait
from backend.wire import protocol
from backend.wire.protocol import COMMAND_NAMES, Keys, ProtocolError, parse_command


def test_keys_are_under_the_robot_id():
    keys = Keys("rescue-1")
    assert keys.state == "hexapod/rescue-1/state"
    assert keys.cmd("velocity", "ana") == "hexapod/rescue-1/cmd/ana/velocity"
    assert keys.cmd("velocity", "console", "bob") == "hexapod/rescue-1/cmd/console/bob/velocity"
    assert keys.command_source("hexapod/rescue-1/cmd/ana/estop") == ("estop", "ana")
    assert keys.command_source("hexapod/rescue-1/cmd/console/bob/gait") == ("gait", "bob via console")
    assert keys.terrain("console", "bob") == "hexapod/rescue-1/terrain/console/bob"
    assert keys.terrain_sender("hexapod/rescue-1/terrain/ana") == "ana"
    assert keys.terrain_sender("hexapod/rescue-1/terrain/console/bob") == "bob via console"
    with pytest.raises(ProtocolError, match="unknown command key"):
        keys.command_source("hexapod/rescue-1/cmd/ana/selfdestruct")
    for bad in ("hexapod/other/cmd/ana/estop", "hexapod/rescue-1/cmd/estop", "hexapod/rescue-1/cmd/a/b/c/estop",
                "hexapod/rescue-1/cmd/@x/estop", "hexapod/rescue-1/cmd/ana//estop"):  # fmt: skip
        with pytest.raises(ProtocolError, match="must be hexapod/rescue-1/cmd/<sender>"):
            keys.command_source(bad)
    with pytest.raises(ProtocolError, match="terrain upload key"):
        keys.terrain_sender("hexapod/rescue-1/terrain")


@pytest.mark.parametrize("bad", ["", "a/b", "*", "@admin", ".hidden", "-x", "a b", "a:b", "x" * 65, None])
def test_keys_refuse_sender_names_that_are_not_one_plain_key_chunk(bad):
    with pytest.raises(ValueError, match="must be 1-64 letters"):
        Keys("hexapod").cmd("velocity", bad)


@pytest.mark.parametrize("bad", ["", "a/b", "*", "robot$", "x" * 65, "a b", None, 7])
def test_keys_refuse_robot_ids_that_are_not_one_key_chunk(bad):
    with pytest.raises(ValueError, match="robot id"):
        Keys(bad)


def test_protocol_parses_each_command_a_person_would_type():
    v = parse_command("velocity", '{"vx_mps": 0.1, "yaw_rate_rad_s": -0.05, "operator": "ana"}')
    assert (v.vx_mps, v.vy_mps, v.yaw_rate_rad_s, v.operator, v.stamp_s) == (0.1, 0.0, -0.05, "ana", None)
    assert parse_command("gait", '{"gait": "one-by-one"}').requested is Gait.ONE_BY_ONE
    assert parse_command("gait", '{"gait": "auto"}').requested is None
    assert parse_command("params", '{"step_period_s": 2}').values == {"step_period_s": 2.0}
    push = parse_command("push", '{"force_n": [0, 300, 0], "duration_s": 0.3}').request
    assert push.force_w_n == (0.0, 300.0, 0.0) and push.duration_s == 0.3 and push.point_body_m is None
    assert parse_command("estop", b"").operator == protocol.DEFAULT_OPERATOR
    reset = parse_command("reset", '{"x_m": 1, "yaw_rad": 7}')
    assert reset.x_m == 1.0 and reset.heading_rad == pytest.approx(7 - 2 * math.pi)
    assert parse_command("lease", '{"action": "release"}').action == "release"


def test_protocol_command_payload_round_trips():
    for name, fields in [
        ("velocity", {"vx_mps": 0.12, "stamp_s": 1.7e9}),
        ("gait", {"gait": "quadruped"}),
        ("push", {"force_n": [1.0, 2.0, 3.0], "duration_s": 0.5, "point_body_m": [0.0, 0.0, 0.09]}),
        ("reset", {"x_m": 0.5}),
    ]:
        payload = protocol.command_payload(name, operator="op", **fields)
        assert json.loads(payload) == {**fields, "operator": "op"}
        assert parse_command(name, payload).operator == "op"


@pytest.mark.parametrize(
    ("name", "payload", "reason"),
    [
        ("velocity", '{"vx": 0.1}', "unknown field `vx`"),
        ("velocity", '{"vx_mps": "fast"}', "vx_mps: expected `float`, got `str`"),
        ("velocity", '{"vx_mps": NaN}', "malformed"),
        ("velocity", '{"vx_mps": Infinity}', "malformed"),
        ("velocity", '{"vx_mps": 1e999}', "vx_mps: number out of range"),
        ("velocity", '{"vx_mps": true}', "vx_mps: expected `float`, got `bool`"),
        ("velocity", '{"vx_mps": 1.5}', r"vx_mps: expected `float` <= 1.0"),
        ("velocity", '{"yaw_rate_rad_s": -3}', r"yaw_rate_rad_s: expected `float` >= -2.0"),
        ("velocity", '{"stamp_s": -5}', "stamp_s"),
        ("velocity", "[0.1, 0, 0]", "expected `object`, got `array`"),
        ("velocity", "{", "truncated"),
        ("velocity", '{"vx_mps": 0.1, "v": 3}', "v: invalid enum value 3; one of 1, 2"),
        ("gait", '{"gait": "moonwalk"}', "gait: invalid enum value 'moonwalk'; one of auto, carry-one"),
        ("gait", '{"gait": "Tripod"}', "gait: invalid enum value"),
        ("gait", '{"gait": 3}', "gait: expected `str`, got `int`"),
        ("gait", "{}", "missing required field `gait`"),
        ("params", "{}", "at least one"),
        ("params", '{"step_period_s": null}', "at least one"),
        ("params", '{"step_period_s": 1e6}', "step_period_s: expected `float` <="),
        ("push", '{"force_n": [1, 2], "duration_s": 1}', "force_n: expected `array` of length 3"),
        ("push", '{"force_n": [1, 2, "x"], "duration_s": 1}', r"force_n\[2\]: expected `float`"),
        ("push", '{"force_n": [1, 2, 3]}', "missing required field `duration_s`"),
        ("push", '{"force_n": [9000, 0, 0], "duration_s": 1}', r"force_n\[0\]: expected `float` <= 5000"),
        ("estop", '{"now": true}', "unknown field `now`"),
        ("reset", '{"x_m": 1e9}', "x_m: expected `float` <= 1000"),
        ("lease", '{"action": "steal"}', "action: invalid enum value 'steal'; one of acquire, release, renew"),
        ("terrain", "{}", "missing required field `path`"),
        ("velocity", '{"operator": "a/b"}', "operator: expected `str` matching"),
        ("velocity", '{"operator": ""}', "operator"),
        ("velocity", b"\xff\xfe\x00", "malformed"),
        ("velocity", "[" * 100000, "bytes"),
        ("velocity", "[" * 5000 + "]" * 5000, "recursion|expected `object`"),
        ("nonsense", "{}", "unknown command"),
    ],
)
def test_protocol_refuses_bad_commands_with_the_reason(name, payload, reason):
    with pytest.raises(ProtocolError, match=reason):
        parse_command(name, payload)


def test_protocol_random_bytes_only_ever_raise_protocol_error(rng):
    for _ in range(2000):
        name = COMMAND_NAMES[rng.integers(len(COMMAND_NAMES))]
        payload = rng.integers(0, 256, rng.integers(0, 200), dtype=np.uint8).tobytes()
        try:
            parse_command(name, payload)
        except ProtocolError:
            pass


def test_protocol_random_json_values_only_ever_raise_protocol_error(rng):
    values = [None, True, -1, 0, 1e308, "x", [], [1, 2, 3], {}, {"a": 1}, [None, None, None], "tripod"]
    fields = ["vx_mps", "vy_mps", "yaw_rate_rad_s", "stamp_s", "gait", "force_n", "duration_s", "point_body_m",
              "x_m", "yaw_rad", "action", "path", "operator", "v", "step_period_s"]  # fmt: skip
    accepted = 0
    for _ in range(3000):
        name = COMMAND_NAMES[rng.integers(len(COMMAND_NAMES))]
        message = {fields[rng.integers(len(fields))]: values[rng.integers(len(values))] for _ in range(rng.integers(4))}
        try:
            parse_command(name, json.dumps(message))
            accepted += 1
        except ProtocolError:
            pass
    assert 0 < accepted < 3000


def test_protocol_encode_sends_nan_as_null():
    assert protocol.encode({"margin": float("nan")}) == b'{"margin":null}'
