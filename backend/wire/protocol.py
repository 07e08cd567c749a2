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
- ``cmd/<sender>/<name>`` (put, operator -> backend): velocity, gait, params,
  push, estop, reset, lease, terrain, lidar; ``<sender>`` is the user that
  put it (the access-control list lets each user put only under its own name),
  and a console that logs its own users in puts ``cmd/<console>/<user>/<name>``;
- ``lidar`` (put, backend -> all): LIDAR points as a sweep produces them;
- ``config``, ``description``, ``map`` (queryables): current configuration and
  parameter bounds, the robot's links for drawing, the elevation map;
- ``terrain/<sender>`` (or ``terrain/<console>/<user>``; queryable with a
  payload): upload a terrain, the reply says whether it was accepted;
- ``access/<user>`` (queryable of the listener that checks passwords): the
  user's role, so that a viewer is told it cannot command.

Identity comes from the key, never from a payload: see :func:`sender_identity`.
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
# a user (or console) name is one key chunk that wildcards match: no '/', '*', '$', '?', '#', and no leading '@'
NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")
DEFAULT_OPERATOR = "anonymous"
VIA = " via "  # "alice via console": a console's user, as the backend names it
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


def check_name(name: str, what: str = "user name") -> str:
    """The name itself, or ValueError: user and console names become key chunks."""
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise ValueError(f"{what} must be 1-64 letters, digits, '_', '.' or '-' (not starting with '.' or '-'), "
                         f"got {name!r}")  # fmt: skip
    return name


def sender_identity(sender: str, user: str | None = None) -> str:
    """Who a command is from: the key's ``sender`` chunk, or ``"<user> via <sender>"`` for a console's user."""
    return sender if user is None else f"{user}{VIA}{sender}"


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
    def terrain_uploads(self) -> str:
        """Wildcard over every sender's terrain upload key."""
        return f"{self.root}/terrain/**"

    def terrain(self, sender: str, user: str | None = None) -> str:
        """Where ``sender`` (for its ``user``, if a console) uploads terrain."""
        return f"{self.root}/terrain/{_sender_path(sender, user)}"

    def terrain_sender(self, key: str) -> str:
        """The identity that uploaded on ``key`` (see :func:`sender_identity`), or ProtocolError."""
        return sender_identity(*_split_sender(key, f"{self.root}/terrain/", 0, "terrain upload"))

    @property
    def commands(self) -> str:
        """Wildcard over every command key."""
        return f"{self.root}/cmd/**"

    @property
    def estops(self) -> str:
        """Wildcard over every sender's e-stop key (their own subscriber and queue)."""
        return self.cmd_any("estop")

    def cmd_any(self, name: str) -> str:
        """Wildcard over command ``name``'s key of every sender (and console user)."""
        if name not in COMMAND_NAMES:
            raise ValueError(f"unknown command {name!r}: one of {', '.join(COMMAND_NAMES)}")
        return f"{self.root}/cmd/**/{name}"

    def cmd(self, name: str, sender: str, user: str | None = None) -> str:
        """The key ``sender`` puts command ``name`` on (for its ``user``, if a console)."""
        if name not in COMMAND_NAMES:
            raise ValueError(f"unknown command {name!r}: one of {', '.join(COMMAND_NAMES)}")
        return f"{self.root}/cmd/{_sender_path(sender, user)}/{name}"

    def command_source(self, key: str) -> tuple[str, str]:
        """(command name, sender identity) of a key under ``cmd/``, or ProtocolError."""
        *chunks, name = _split_sender(key, f"{self.root}/cmd/", 1, "command")
        if name not in COMMAND_NAMES:
            raise ProtocolError(f"unknown command key {key!r}: commands are {', '.join(COMMAND_NAMES)}")
        return name, sender_identity(*chunks)

    @property
    def access(self) -> str:
        """Wildcard over the ``access/<user>`` keys (the listener answers with the user's role)."""
        return f"{self.root}/access/*"

    def access_of(self, user: str) -> str:
        return f"{self.root}/access/{user}"


def _sender_path(sender: str, user: str | None) -> str:
    check_name(sender, "sender")
    return sender if user is None else f"{sender}/{check_name(user)}"


def _split_sender(key: str, prefix: str, tail: int, what: str) -> list[str]:
    """The chunks of ``key`` after ``prefix``: sender, optional user, then ``tail`` more; ProtocolError if not."""
    chunks = key[len(prefix) :].split("/") if key.startswith(prefix) else []
    if len(chunks) not in (1 + tail, 2 + tail) or not all(NAME_RE.match(c) for c in chunks[: len(chunks) - tail]):
        raise ProtocolError(f"{what} key {key!r} must be {prefix}<sender>[/<user>]" + "/<name>" * tail)
    return chunks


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
