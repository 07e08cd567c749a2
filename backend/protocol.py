"""The wire protocol: Zenoh key expressions and the JSON messages on them (version 1).

Everything the backend, the console, the teleop terminal and any other client
exchange is defined here and in ``docs/protocol.md`` (which a client in any
language can be written from). This module has no Zenoh and no MuJoCo in it:
it turns bytes into typed commands (or a :class:`ProtocolError` naming the
problem) and typed state into bytes.

Keys, under ``hexapod/<robot_id>/``:

- ``state`` (put, backend -> all): the robot's state at the state rate;
- ``events`` (put, backend -> all): gait changes, refusals, warnings;
- ``alive`` (liveliness token of the backend);
- ``cmd/<name>`` (put, operator -> backend): velocity, gait, params, push,
  estop, reset, lease, terrain, lidar;
- ``lidar`` (put, backend -> all): LIDAR points as a sweep produces them;
- ``config``, ``description``, ``map`` (queryables): current configuration and
  parameter bounds, the robot's links for drawing, the elevation map;
- ``terrain`` (queryable with a payload): upload a terrain, the reply says
  whether it was accepted.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any

from backend.control.gaits import Gait, GaitParams
from backend.frames import PushRequest
from backend.params import bounds_of

PROTOCOL_VERSION = 1
KEY_ROOT = "hexapod"
ROBOT_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
OPERATOR_RE = re.compile(r"^[A-Za-z0-9_.@:-]{1,64}$")
DEFAULT_OPERATOR = "anonymous"
MAX_COMMAND_BYTES = 16 * 1024  # a command is a few hundred bytes; anything larger is refused unread
MAX_UPLOAD_BYTES = 256 * 1024 * 1024  # a terrain upload (the console and the backend both hold to it)
MAX_STAMP_S = 1e11  # a timestamp beyond year 5000 is garbage

COMMAND_NAMES = ("velocity", "gait", "params", "push", "estop", "reset", "lease", "terrain", "lidar")
LIDAR_ACTIONS = ("sweep", "stop")
LEASE_ACTIONS = ("acquire", "renew", "release")


class ProtocolError(ValueError):
    """A message that cannot be accepted; the text says why (it is sent back to the operator)."""


def check_robot_id(robot_id: str) -> str:
    """The id itself, or ValueError: ids become key-expression chunks, so no '/', '*', '$', '?' or '#'."""
    if not isinstance(robot_id, str) or not ROBOT_ID_RE.match(robot_id):
        raise ValueError(f"robot id must be 1-64 letters, digits, '_' or '-', got {robot_id!r}")
    return robot_id


@dataclass(frozen=True)
class Keys:
    """The key expressions of one robot."""

    robot_id: str

    def __post_init__(self) -> None:
        check_robot_id(self.robot_id)

    @property
    def root(self) -> str:
        return f"{KEY_ROOT}/{self.robot_id}"

    @property
    def state(self) -> str:
        return f"{self.root}/state"

    @property
    def events(self) -> str:
        return f"{self.root}/events"

    @property
    def alive(self) -> str:
        return f"{self.root}/alive"

    @property
    def lidar(self) -> str:
        return f"{self.root}/lidar"

    @property
    def config(self) -> str:
        return f"{self.root}/config"

    @property
    def description(self) -> str:
        return f"{self.root}/description"

    @property
    def map(self) -> str:
        return f"{self.root}/map"

    @property
    def terrain(self) -> str:
        return f"{self.root}/terrain"

    @property
    def commands(self) -> str:
        """Wildcard over every command key."""
        return f"{self.root}/cmd/**"

    def cmd(self, name: str) -> str:
        if name not in COMMAND_NAMES:
            raise ValueError(f"unknown command {name!r}: one of {', '.join(COMMAND_NAMES)}")
        return f"{self.root}/cmd/{name}"

    def command_name(self, key: str) -> str:
        """The command named by a key under ``cmd/``, or ProtocolError."""
        prefix = f"{self.root}/cmd/"
        name = key[len(prefix) :] if key.startswith(prefix) else ""
        if name not in COMMAND_NAMES:
            raise ProtocolError(f"unknown command key {key!r}: commands are {', '.join(COMMAND_NAMES)}")
        return name


# --------------------------------------------------------------------------- commands


@dataclass(frozen=True)
class VelocityCmd:
    """Body-frame velocity; expires after the deadman time unless repeated."""

    operator: str
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    yaw_rate_rad_s: float = 0.0
    stamp_s: float | None = None  # sender's clock, echoed in the state for latency measurement


AUTO_GAIT = "auto"  # the gait command's rolling choice (backend.control.gait_selector)


@dataclass(frozen=True)
class GaitCmd:
    operator: str
    gait: Gait | None  # None: auto


@dataclass(frozen=True)
class ParamsCmd:
    """A partial update of the current gait's parameters (only the fields given change)."""

    operator: str
    values: dict[str, float]


@dataclass(frozen=True)
class PushCmd:
    operator: str
    request: PushRequest


@dataclass(frozen=True)
class EstopCmd:
    operator: str


@dataclass(frozen=True)
class ResetCmd:
    """Stand the robot again at (x, y, yaw) on the current terrain; clears an e-stop."""

    operator: str
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class LeaseCmd:
    operator: str
    action: str


@dataclass(frozen=True)
class TerrainCmd:
    """Load a terrain file that lies on the backend's machine (uploads go through the ``terrain`` query)."""

    operator: str
    path: str


@dataclass(frozen=True)
class LidarCmd:
    """Start a LIDAR sweep (half a spindle turn) or stop one."""

    operator: str
    action: str


Cmd = VelocityCmd | GaitCmd | ParamsCmd | PushCmd | EstopCmd | ResetCmd | LeaseCmd | TerrainCmd | LidarCmd

MAX_RESET_OFFSET_M = 1000.0
GAIT_PARAM_NAMES = tuple(bounds_of(GaitParams))


def _json_object(payload: bytes | bytearray | memoryview | str, what: str) -> dict[str, Any]:
    if isinstance(payload, str):
        payload = payload.encode()
    raw = bytes(payload)
    if len(raw) > MAX_COMMAND_BYTES:
        raise ProtocolError(f"{what} is {len(raw)} bytes, more than the {MAX_COMMAND_BYTES} allowed")
    if not raw.strip():
        return {}
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ProtocolError(f"{what} is not UTF-8 text (JSON expected)") from None
    try:
        value = json.loads(text, parse_constant=_reject_constant)
    except ProtocolError:
        raise
    except (json.JSONDecodeError, RecursionError) as err:
        raise ProtocolError(f"{what} is not valid JSON: {err}") from None
    if not isinstance(value, dict):
        raise ProtocolError(f"{what} must be a JSON object, got {type(value).__name__}")
    return value


def _reject_constant(name: str) -> float:
    raise ProtocolError(f"{name} is not a finite number")


def _number(fields: dict[str, Any], name: str, default: float | None = None) -> float:
    value = fields.get(name, default)
    if value is None:
        raise ProtocolError(f"field {name!r} is required")
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError(f"field {name!r} must be a number, got {json.dumps(value)[:40]}")
    value = float(value)
    if not math.isfinite(value):
        raise ProtocolError(f"field {name!r} must be finite, got {value}")
    return value


def _vector(fields: dict[str, Any], name: str) -> tuple[float, float, float]:
    value = fields.get(name)
    if not isinstance(value, list) or len(value) != 3:
        raise ProtocolError(f"field {name!r} must be a list of 3 numbers, got {json.dumps(value)[:40]}")
    return tuple(_number({"v": v}, "v") for v in value)  # type: ignore[return-value]


def _only(fields: dict[str, Any], allowed: tuple[str, ...], command: str) -> None:
    unknown = sorted(set(fields) - set(allowed) - {"operator", "v"})
    if unknown:
        raise ProtocolError(
            f"{command}: unknown field {unknown[0]!r}; expected {', '.join(allowed) or 'no fields'} (and operator)"
        )
    version = fields.get("v", PROTOCOL_VERSION)
    if version != PROTOCOL_VERSION:
        raise ProtocolError(f"{command}: protocol version {version!r} is not supported (this backend speaks 1)")


def _operator(fields: dict[str, Any]) -> str:
    operator = fields.get("operator", DEFAULT_OPERATOR)
    if not isinstance(operator, str) or not OPERATOR_RE.match(operator):
        raise ProtocolError("operator must be 1-64 letters, digits or _.@:- characters")
    return operator


def parse_command(name: str, payload: bytes | bytearray | memoryview | str) -> Cmd:
    """A typed command from the payload of ``cmd/<name>``, or ProtocolError naming the problem.

    Checks shape and type (finite numbers, known fields, known gait). Limits that
    depend on the robot's state (speed, parameter bounds, push size) are checked
    by the backend, which refuses with the reason too.
    """
    if name not in COMMAND_NAMES:
        raise ProtocolError(f"unknown command {name!r}: one of {', '.join(COMMAND_NAMES)}")
    fields = _json_object(payload, f"{name} command")
    operator = _operator(fields)
    if name == "velocity":
        _only(fields, ("vx_mps", "vy_mps", "yaw_rate_rad_s", "stamp_s"), name)
        stamp = None if fields.get("stamp_s") is None else _number(fields, "stamp_s")
        if stamp is not None and not 0.0 <= stamp <= MAX_STAMP_S:
            raise ProtocolError(f"stamp_s must be seconds since the epoch, got {stamp}")
        return VelocityCmd(
            operator,
            _number(fields, "vx_mps", 0.0),
            _number(fields, "vy_mps", 0.0),
            _number(fields, "yaw_rate_rad_s", 0.0),
            stamp,
        )
    if name == "gait":
        _only(fields, ("gait",), name)
        gait = fields.get("gait")
        if not isinstance(gait, str):
            raise ProtocolError(f"field 'gait' must be one of {', '.join(g.value for g in Gait)}, {AUTO_GAIT}")
        if gait.strip().lower() == AUTO_GAIT:
            return GaitCmd(operator, None)
        try:
            return GaitCmd(operator, Gait.parse(gait))
        except ValueError as err:
            raise ProtocolError(str(err)) from None
    if name == "params":
        _only(fields, GAIT_PARAM_NAMES, name)
        values = {key: _number(fields, key) for key in GAIT_PARAM_NAMES if key in fields}
        if not values:
            raise ProtocolError(f"params: give at least one of {', '.join(GAIT_PARAM_NAMES)}")
        return ParamsCmd(operator, values)
    if name == "push":
        _only(fields, ("force_n", "duration_s", "point_body_m"), name)
        point = None if fields.get("point_body_m") is None else _vector(fields, "point_body_m")
        return PushCmd(operator, PushRequest(_vector(fields, "force_n"), _number(fields, "duration_s"), point))
    if name == "estop":
        _only(fields, (), name)
        return EstopCmd(operator)
    if name == "reset":
        _only(fields, ("x_m", "y_m", "yaw_rad"), name)
        x, y, yaw = (_number(fields, key, 0.0) for key in ("x_m", "y_m", "yaw_rad"))
        if max(abs(x), abs(y)) > MAX_RESET_OFFSET_M:
            raise ProtocolError(f"reset position must be within {MAX_RESET_OFFSET_M:.0f} m of the origin")
        return ResetCmd(operator, x, y, math.remainder(yaw, math.tau))
    if name == "lease":
        _only(fields, ("action",), name)
        action = fields.get("action", "acquire")
        if action not in LEASE_ACTIONS:
            raise ProtocolError(f"lease action must be one of {', '.join(LEASE_ACTIONS)}, got {action!r}")
        return LeaseCmd(operator, action)
    if name == "lidar":
        _only(fields, ("action",), name)
        action = fields.get("action", "sweep")
        if action not in LIDAR_ACTIONS:
            raise ProtocolError(f"lidar action must be one of {', '.join(LIDAR_ACTIONS)}, got {action!r}")
        return LidarCmd(operator, action)
    _only(fields, ("path",), name)
    path = fields.get("path")
    if not isinstance(path, str) or not path.strip():
        raise ProtocolError("terrain: field 'path' must name a file on the backend's machine")
    return TerrainCmd(operator, path)


def encode(message: dict[str, Any]) -> bytes:
    """Compact JSON bytes of a message (NaN is not JSON: callers pass None instead)."""
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()


def command_payload(name: str, operator: str | None = None, **fields: Any) -> bytes:
    """The bytes a client puts on ``cmd/<name>``; checked by :func:`parse_command` before they leave."""
    message = dict(fields)
    if operator is not None:
        message["operator"] = operator
    payload = encode(message)
    parse_command(name, payload)
    return payload


def decode(payload: bytes | bytearray | memoryview, what: str = "message") -> dict[str, Any]:
    """A JSON object from a backend message (state, event, query reply)."""
    try:
        value = json.loads(bytes(payload))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ProtocolError(f"{what} is not valid JSON: {err}") from None
    if not isinstance(value, dict):
        raise ProtocolError(f"{what} must be a JSON object")
    return value


def decode_floats(text: str, shape: tuple[int, ...]) -> Any:
    """A float32 array from a message's base64 field (``heights_b64``, ``points_b64``...); ProtocolError if
    its size does not match ``shape``."""
    import base64

    import numpy as np

    try:
        values = np.frombuffer(base64.b64decode(text, validate=True), dtype="<f4")
    except (ValueError, TypeError) as err:
        raise ProtocolError(f"not base64 float32 data: {err}") from None
    if values.size != int(np.prod(shape)):
        raise ProtocolError(f"expected {int(np.prod(shape))} float32 values for shape {shape}, got {values.size}")
    return values.reshape(shape).astype(float)


def decode_grid(message: dict[str, Any]) -> dict[str, Any] | None:
    """From a ``map`` message of kind ``grid``: ``heights`` (rows, cols) [m] (NaN unknown), ``first_centre_xy_m``,
    ``resolution_m``, ``traversability`` (rows, cols) or None, ``points`` (k, 3) or None. None for flat ground."""
    if message.get("kind") != "grid":
        return None
    shape = tuple(message["shape"])
    grid = {
        "heights": decode_floats(message["heights_b64"], shape),
        "first_centre_xy_m": tuple(message["origin_xy_m"]),
        "resolution_m": float(message["resolution_m"]),
        "traversability": None,
        "points": None,
    }
    if message.get("traversability_b64"):
        grid["traversability"] = decode_floats(message["traversability_b64"], shape)
    if message.get("points_b64"):
        grid["points"] = decode_floats(message["points_b64"], (int(message["points_count"]), 3))
    return grid
