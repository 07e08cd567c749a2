"""Protocol v2's typed messages (backend.wire.messages): every decoder fed garbage answers with one line naming
the problem; what a real backend tick publishes matches its struct field for field; the published JSON Schema
is the one the structs give; every limit comes from backend.control.command."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest

from backend.control import command as limits
from backend.wire import messages, protocol
from backend.wire.messages import COMMAND_TYPES, ProtocolError, decode_backend, decode_command

SCHEMA = Path(__file__).parents[1] / "docs" / "protocol-schema.json"

GARBAGE = [
    (b"{", "truncated"),
    (b"\xff\xfe", "malformed"),
    (b"[]", "expected `object`, got `array`"),
    (b"null", "expected `object`, got `null`"),
    (b'"estop"', "expected `object`, got `str`"),
    (b'{"v": 3}', "v: invalid enum value 3; one of 1, 2"),
    (b'{"v": 2, "surprise": 1}', "unknown field `surprise`"),
    (b'{"operator": 7}', "operator: expected `str`, got `int`"),
    (b'{"operator": "a b"}', "operator: expected `str` matching"),
    (b"[" * 2000 + b"]" * 2000, "expected `object`, got `array`"),
    (b'{"operator": "' + b"x" * 20000 + b'"}', "bytes, more than the 16384 allowed"),
]


@pytest.mark.parametrize("name", list(COMMAND_TYPES))
@pytest.mark.parametrize(("payload", "problem"), GARBAGE, ids=[g[1][:24] for g in GARBAGE])
def test_wire_every_command_decoder_names_the_problem_in_one_line(name, payload, problem):
    with pytest.raises(ProtocolError) as caught:
        decode_command(name, payload)
    text = str(caught.value)
    assert "\n" not in text and text.startswith(f"{name} command"), text
    assert any(p in text for p in problem.split("|")), text


@pytest.mark.parametrize(
    ("name", "payload", "problem"),
    [
        ("velocity", b'{"vx_mps": %r}' % (limits.MAX_SPEED_MPS + 0.01), f"vx_mps: expected `float` <= {1.0}"),
        ("velocity", b'{"yaw_rate_rad_s": %r}' % (limits.MAX_YAW_RATE_RAD_S + 0.01), "yaw_rate_rad_s: expected"),
        ("velocity", b'{"stamp_s": 1e12}', "stamp_s: expected `float` <= 100000000000"),
        ("push", b'{"force_n": [0, 0, %r], "duration_s": 1}' % (limits.PUSH_MAX_FORCE_N + 1), "force_n[2]"),
        ("push", b'{"force_n": [0, 0, 1], "duration_s": %r}' % (limits.PUSH_MAX_DURATION_S + 1), "duration_s"),
        ("push", b'{"force_n": [0, 0, 1], "duration_s": 0}', "duration_s: expected `float` > 0.0"),
        ("reset", b'{"y_m": %r}' % (limits.MAX_RESET_OFFSET_M + 1), "y_m: expected `float` <="),
        ("terrain", b'{"path": "%s"}' % (b"a" * (messages.MAX_PATH_CHARS + 1)), "path: expected `str` of length <="),
        ("gait", b'{"gait": "TRIPOD"}', "gait: invalid enum value 'TRIPOD'; one of auto,"),
        ("lidar", b'{"action": "spin"}', "action: invalid enum value 'spin'; one of stop, sweep"),
        ("params", b'{"step_period_s": "2"}', "step_period_s: expected `float | null`, got `str`"),
    ],
)
def test_wire_command_bounds_are_the_limits_defined_once(name, payload, problem):
    with pytest.raises(ProtocolError, match=problem.replace("[", r"\[").replace("]", r"\]")):
        decode_command(name, payload)


def test_wire_commands_of_v1_and_v2_decode_to_the_same_struct():
    v1 = decode_command("velocity", b'{"v": 1, "vx_mps": 0.2, "stamp_s": 1.7e9}')
    v2 = decode_command("velocity", b'{"vx_mps": 0.2, "stamp_s": 1.7e9}')
    assert isinstance(v1, messages.VelocityCmd) and (v1.vx_mps, v1.stamp_s) == (v2.vx_mps, v2.stamp_s)
    assert v2.v == 2 and decode_command("estop", b"  ") == messages.EstopCmd()


BACKEND_GARBAGE = [
    ("state", b"{}", "state: object missing required field"),
    ("state", b'{"robot_id": 1}', "state: robot_id: expected `str`, got `int`"),
    ("state", b"[1, 2]", "state: expected `object`, got `array`"),
    ("event", b'{"t_s": 0, "wall_s": 0, "kind": "x"}', "event: object missing required field `message`"),
    ("event", b'{"t_s": "now", "wall_s": 0, "kind": "x", "message": ""}', "event: t_s: expected `float`"),
    ("lidar", b'{"t_s": 0, "count": 1, "sweep_progress": 0, "dtype": "<f8", "points_b64": ""}', "lidar: dtype"),
    ("reply", b'{"accepted": "yes"}', "reply: accepted: expected `bool`, got `str`"),
    ("reply", b"\x00", "reply: json is malformed"),
]


@pytest.mark.parametrize(("what", "payload", "problem"), BACKEND_GARBAGE)
def test_wire_every_backend_message_decoder_names_the_problem_in_one_line(what, payload, problem):
    with pytest.raises(ProtocolError) as caught:
        decode_backend(what, payload)
    text = str(caught.value)
    assert "\n" not in text and text.lower().startswith(problem.lower()), text


def test_wire_backend_messages_ignore_fields_a_newer_backend_adds_and_read_like_dicts():
    event = decode_backend("event", b'{"t_s": 1, "wall_s": 2, "kind": "gait", "message": "m", "new": [1]}')
    assert event["kind"] == event.kind == "gait" and event.get("operator") is None and "operator" not in event
    assert event.get("count", 1) == 1 and "kind" in event
    with pytest.raises(KeyError):
        event["nope"]


def _fields_match(value: object, raw: object, where: str) -> None:
    """Every key of the raw JSON is a field of the struct and every field is in the JSON, recursively."""
    if isinstance(value, msgspec.Struct):
        assert isinstance(raw, dict), where
        assert set(raw) == set(value.__struct_fields__), (where, set(raw) ^ set(value.__struct_fields__))
        for name in value.__struct_fields__:
            _fields_match(getattr(value, name), raw[name], f"{where}.{name}")
    elif isinstance(value, list) and value and isinstance(value[0], msgspec.Struct):
        for i, (v, r) in enumerate(zip(value, raw, strict=True)):
            _fields_match(v, r, f"{where}[{i}]")


def test_wire_a_real_backend_state_matches_its_struct_field_for_field(tmp_path):
    from backend.service.backend import Backend, ServiceConfig
    from backend.service.publishing import state_message
    from backend.wire.link import LinkOptions
    from tests.procs import free_port

    with Backend(ServiceConfig(speed=None), LinkOptions(listen=(f"tcp/127.0.0.1:{free_port()}",))) as backend:
        for _ in range(200):
            backend.tick()
        raw = protocol.encode(state_message("hexapod", 7, backend._publisher._latest))
        config = json.loads(backend._config_bytes)
    state = decode_backend("state", raw)
    _fields_match(state, json.loads(raw), "state")
    assert state.seq == 7 and state["legs"][0]["leg"] == 1 and len(state.links) == len(state["links"])
    assert config["limits"] == limits.limits() and config["v"] == messages.PROTOCOL_VERSION
    assert config["max_upload_bytes"] == limits.MAX_UPLOAD_BYTES


def test_wire_published_json_schema_is_the_structs_own():
    schema = messages.json_schema()
    assert set(schema["$defs"]) >= {cls.__name__ for cls in COMMAND_TYPES.values()} | {"State", "Event"}
    velocity = schema["$defs"]["VelocityCmd"]
    assert velocity["properties"]["vx_mps"]["maximum"] == limits.MAX_SPEED_MPS
    assert velocity.get("additionalProperties") is False  # strict: unknown fields are refused
    assert json.loads(SCHEMA.read_text()) == schema, "regenerate: python -m backend.wire.messages > " + str(SCHEMA)


def test_numpy_values_encode_as_plain_json_numbers():
    """A terrain reply's start pose and overview come from numpy: they go out as numbers and lists."""
    import numpy as np

    body = {"start": (np.float64(1.25), np.float32(-0.5)), "shape": np.array([3, 4]), "nan": float("nan")}
    assert messages.encode(body) == b'{"start":[1.25,-0.5],"shape":[3,4],"nan":null}'
