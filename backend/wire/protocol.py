"""The wire protocol: Zenoh key expressions and the JSON messages on them (version 2).

Everything the backend, the console, the teleop terminal and any other client
exchange is defined here, in :mod:`backend.wire.messages` (the messages as typed
structs, each with its JSON Schema) and in ``docs/protocol.md`` (which a client
in any language can be written from). This module has no Zenoh and no MuJoCo
in it: it turns bytes into typed commands (or a :class:`ProtocolError` naming
the problem) and typed messages into bytes.

Keys, under ``hexapod/<robot_id>/``:

- ``state`` (put, backend -> all): the robot's state at the state rate;
- ``events`` (put, backend -> all): gait changes, refusals, warnings;
- ``alive`` (liveliness token of the backend);
- ``cmd/<sender>/<name>`` (put, operator -> backend): velocity, gait, params,
  push, estop, reset, lease, terrain, lidar, record; ``<sender>`` is the user that
  put it (the access-control list lets each user put only under its own name),
  and a console that logs its own users in puts ``cmd/<console>/<user>/<name>``;
- ``lidar`` (put, backend -> all): LIDAR points as a sweep produces them;
- ``reply/<sender>`` (or ``reply/<console>/<user>``; put, backend -> that
  sender only): the full refusal of a command the sender gave (the events
  stream carries only a short line);
- ``config``, ``description``, ``map`` (queryables): current configuration and
  parameter bounds, the robot's links for drawing, the elevation map;
- ``terrain/<sender>`` (or ``terrain/<console>/<user>``; queryable with a
  payload): upload a terrain, the reply says whether it was accepted;
- ``access/<user>`` (queryable of the listener that checks passwords): the
  user's role, so that a viewer is told it cannot command.

Identity comes from the key, never from a payload: see :func:`sender_identity`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import msgspec

from backend.control.command import MAX_COMMAND_BYTES, MAX_RESET_OFFSET_M, MAX_STAMP_S, MAX_UPLOAD_BYTES
from backend.wire.messages import (
    AUTO_GAIT,
    COMMAND_NAMES,
    COMMAND_TYPES,
    DEFAULT_OPERATOR,
    GAIT_PARAM_NAMES,
    PROTOCOL_VERSION,
    Command,
    EstopCmd,
    GaitCmd,
    LeaseCmd,
    LidarCmd,
    ParamsCmd,
    ProtocolError,
    PushCmd,
    RecordCmd,
    ResetCmd,
    TerrainCmd,
    VelocityCmd,
    decode_backend,
    decode_command,
    encode,
)

__all__ = [  # the commands and limits, re-exported: a client imports the protocol from here
    "AUTO_GAIT", "COMMAND_NAMES", "COMMAND_TYPES", "DEFAULT_OPERATOR", "GAIT_PARAM_NAMES", "MAX_COMMAND_BYTES",
    "MAX_RESET_OFFSET_M", "MAX_STAMP_S", "MAX_UPLOAD_BYTES", "PROTOCOL_VERSION", "Cmd", "Command", "EstopCmd",
    "GaitCmd", "Keys", "LeaseCmd", "LidarCmd", "ParamsCmd", "ProtocolError", "PushCmd", "RecordCmd", "ResetCmd",
    "TerrainCmd", "VelocityCmd", "command_payload", "decode", "decode_backend", "encode", "parse_command",
]  # fmt: skip

KEY_ROOT = "hexapod"
ROBOT_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
OPERATOR_RE = re.compile(r"^[A-Za-z0-9_.@:-]{1,64}$")
# a user (or console) name is one key chunk that wildcards match: no '/', '*', '$', '?', '#', and no leading '@'
NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")
VIA = " via "  # "alice via console": a console's user, as the backend names it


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

    def reply(self, sender: str, user: str | None = None) -> str:
        """Where the backend puts refusals meant for ``sender`` (for its ``user``, if a console) alone."""
        return f"{self.root}/reply/{_sender_path(sender, user)}"

    def reply_to(self, identity: str) -> str:
        """:meth:`reply` of a sender identity as :func:`sender_identity` makes it (``"alice via console"``)."""
        user, via, sender = identity.partition(VIA)
        return self.reply(sender, user) if via else self.reply(identity)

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


# --------------------------------------------------------------------------- messages

Cmd = VelocityCmd | GaitCmd | ParamsCmd | PushCmd | EstopCmd | ResetCmd | LeaseCmd | TerrainCmd | LidarCmd | RecordCmd


def parse_command(name: str, payload: bytes | bytearray | memoryview | str) -> Command:
    """A typed command from the payload of ``cmd/<name>``, or ProtocolError naming the problem
    (:func:`backend.wire.messages.decode_command`: parsed once, straight into its struct)."""
    return decode_command(name, payload)


def command_payload(name: str, operator: str | None = None, **fields: Any) -> bytes:
    """The bytes a client puts on ``cmd/<name>``; checked by :func:`parse_command` before they leave."""
    message = dict(fields)
    if operator is not None:
        message["operator"] = operator
    payload = encode(message)
    parse_command(name, payload)
    return payload


_PLAIN = msgspec.json.Decoder()


def decode(payload: bytes | bytearray | memoryview, what: str = "message") -> dict[str, Any]:
    """A JSON object from a backend message without a struct of its own (``config``, ``description``,
    ``map``, query replies); ProtocolError if it is not one. State, events and LIDAR points:
    :func:`decode_backend`."""
    try:
        value = _PLAIN.decode(payload)
    except (msgspec.DecodeError, RecursionError) as err:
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
