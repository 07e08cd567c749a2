"""The wire protocol's messages (version 2) as typed structs: one definition each gives validation, fast JSON
and the JSON Schema that docs/protocol.md shows.

Commands (operator -> backend) are strict: an unknown field, a wrong type, a
number outside its bounds or a version other than 1 or 2 is refused with one
line naming the field and the problem (:func:`decode_command`). Messages from
the backend (state, events, LIDAR points, query replies) are decoded just as
strictly, except that unknown fields are ignored, so that a client keeps
working when a later backend adds one. Each payload is parsed once, straight
into its struct (msgspec, compiled decoders made once per type).

Backend messages support ``message["field"]`` and ``message.get("field")`` as
well as attribute access, so code written against v1's dictionaries reads
them unchanged.

No Zenoh and no MuJoCo in here; the bounds come from backend.control.command
(each limit is defined there once).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import msgspec
import msgspec.inspect
import numpy as np
from msgspec import Meta, Struct

from backend.control.command import (
    MAX_COMMAND_BYTES,
    MAX_RESET_OFFSET_M,
    MAX_SPEED_MPS,
    MAX_STAMP_S,
    MAX_YAW_RATE_RAD_S,
    PUSH_MAX_DURATION_S,
    PUSH_MAX_FORCE_N,
)
from backend.control.gaits import Gait, GaitParams
from backend.frames import PushRequest
from backend.params import bounds_of

PROTOCOL_VERSION = 2
Version = Literal[1, 2]  # commands of v1 have the same fields: both are accepted
OPERATOR_PATTERN = r"^[A-Za-z0-9_.@:-]{1,64}$"
DEFAULT_OPERATOR = "anonymous"
AUTO_GAIT = "auto"  # the gait command's rolling choice (backend.control.gait_selector)
MAX_PATH_CHARS = 4096
BIG = 1e12  # a bound that makes a number finite (JSON has no NaN, but 1e999 decodes to inf)

Operator = Annotated[str, Meta(pattern=OPERATOR_PATTERN, description="a label only: the key names the sender")]
Finite = Annotated[float, Meta(ge=-BIG, le=BIG)]
Speed = Annotated[float, Meta(ge=-MAX_SPEED_MPS, le=MAX_SPEED_MPS, description="[m/s], body frame")]
YawRate = Annotated[float, Meta(ge=-MAX_YAW_RATE_RAD_S, le=MAX_YAW_RATE_RAD_S, description="[rad/s]")]
Stamp = Annotated[float, Meta(ge=0.0, le=MAX_STAMP_S, description="sender's clock [s since the epoch]")]
Offset = Annotated[float, Meta(ge=-MAX_RESET_OFFSET_M, le=MAX_RESET_OFFSET_M, description="[m]")]
Force = Annotated[float, Meta(ge=-PUSH_MAX_FORCE_N, le=PUSH_MAX_FORCE_N, description="[N], world frame")]
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]

GaitName = Literal[(*(g.value for g in Gait), AUTO_GAIT)]  # type: ignore[valid-type]


class ProtocolError(ValueError):
    """A message that cannot be accepted; the text (one line) says why (it is sent back to the operator)."""


class Command(Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """Fields every command may carry. ``operator`` is a label; the backend replaces it by the key's sender."""

    operator: Operator = DEFAULT_OPERATOR
    v: Version = PROTOCOL_VERSION


class VelocityCmd(Command, kw_only=True):
    """Body-frame velocity; expires after the deadman time unless repeated."""

    vx_mps: Speed = 0.0
    vy_mps: Speed = 0.0
    yaw_rate_rad_s: YawRate = 0.0
    stamp_s: Stamp | None = None  # echoed in the state as ``velocity_stamp_s`` once applied


class GaitCmd(Command, kw_only=True):
    gait: GaitName

    @property
    def requested(self) -> Gait | None:
        """The gait asked for; None for the rolling (auto) choice."""
        return None if self.gait == AUTO_GAIT else Gait(self.gait)


class PushCmd(Command, kw_only=True):
    force_n: tuple[Force, Force, Force]
    duration_s: Annotated[float, Meta(gt=0.0, le=PUSH_MAX_DURATION_S, description="[s]")]
    point_body_m: tuple[Finite, Finite, Finite] | None = None  # None: at the centre of mass

    @property
    def request(self) -> PushRequest:
        return PushRequest(self.force_n, self.duration_s, self.point_body_m)


class EstopCmd(Command, kw_only=True):
    """Freeze motion until a reset; anyone with command rights may send it."""


class ResetCmd(Command, kw_only=True):
    """Stand the robot again at (x, y, yaw) on the current terrain; clears an e-stop."""

    x_m: Offset = 0.0
    y_m: Offset = 0.0
    yaw_rad: Finite = 0.0

    @property
    def heading_rad(self) -> float:
        """``yaw_rad`` wrapped to [-pi, pi]."""
        return math.remainder(self.yaw_rad, math.tau)


class LeaseCmd(Command, kw_only=True):
    action: Literal["acquire", "renew", "release"] = "acquire"


class TerrainCmd(Command, kw_only=True):
    """Load a terrain file inside the backend's terrain folders (uploads go through the ``terrain`` query)."""

    path: Annotated[str, Meta(min_length=1, max_length=MAX_PATH_CHARS)]


class LidarCmd(Command, kw_only=True):
    """Start a LIDAR sweep (half a spindle turn) or stop one."""

    action: Literal["sweep", "stop"] = "sweep"


class RecordCmd(Command, kw_only=True):
    """Start recording everything that crosses the protocol to a new MCAP file in the backend's recording
    folder, or stop that recording (the console's Record toggle)."""

    action: Literal["start", "stop"] = "start"


GAIT_PARAM_NAMES = tuple(bounds_of(GaitParams))


def params_values(command: Any) -> dict[str, float]:
    """The parameters a ``params`` command sets (the fields it gave)."""
    return {name: getattr(command, name) for name in GAIT_PARAM_NAMES if getattr(command, name) is not None}


def _params_struct() -> type[Command]:
    fields = [
        (name, Annotated[float, Meta(ge=b.min, le=b.max, description=f"[{b.unit}]" if b.unit else "")] | None, None)
        for name, b in bounds_of(GaitParams).items()
    ]
    cls = msgspec.defstruct("ParamsCmd", fields, bases=(Command,), forbid_unknown_fields=True, frozen=True,
                            kw_only=True, module=__name__,
                            namespace={"values": property(params_values)})  # fmt: skip
    cls.__doc__ = "A partial update of the current gait's parameters (only the fields given change)."
    return cls


ParamsCmd: Any = _params_struct()


COMMAND_TYPES: dict[str, type[Command]] = {
    "velocity": VelocityCmd,
    "gait": GaitCmd,
    "params": ParamsCmd,
    "push": PushCmd,
    "estop": EstopCmd,
    "reset": ResetCmd,
    "lease": LeaseCmd,
    "terrain": TerrainCmd,
    "lidar": LidarCmd,
    "record": RecordCmd,
}
COMMAND_NAMES = tuple(COMMAND_TYPES)
_COMMAND_DECODERS = {name: msgspec.json.Decoder(cls) for name, cls in COMMAND_TYPES.items()}


def _numpy_values(value: Any) -> Any:
    """msgspec's hook for what it does not know: numpy scalars and arrays as plain numbers and lists."""
    if isinstance(value, np.generic | np.ndarray):
        return value.tolist()
    raise NotImplementedError(f"Encoding objects of type {type(value).__name__} is unsupported")


_ENCODER = msgspec.json.Encoder(enc_hook=_numpy_values)


def _problem(what: str, err: Exception, cls: type | None = None) -> str:
    """One line: msgspec's 'Expected `float` <= 1.0 - at `$.vx_mps`' as 'vx_mps: expected `float` <= 1.0'
    (an invalid choice of ``cls``'s field also lists the choices)."""
    text, _, where = str(err).partition(" - at `$")
    text = text.splitlines()[0] if text else type(err).__name__
    field = where.rstrip("`").lstrip(".")
    if cls is not None and field and text.startswith("Invalid enum value"):
        choices = _CHOICES.get((cls, field))
        if choices:
            text += f"; one of {', '.join(map(str, choices))}"
    return f"{what}: {field + ': ' if field else ''}{text[:1].lower()}{text[1:]}"


def _choices() -> dict[tuple[type, str], tuple[Any, ...]]:
    """(struct, field) -> the allowed values of each Literal field of the commands."""
    found = {}
    for cls in COMMAND_TYPES.values():
        for f in msgspec.inspect.type_info(cls).fields:  # type: ignore[union-attr]
            if isinstance(f.type, msgspec.inspect.LiteralType):
                found[(cls, f.encode_name)] = f.type.values
    return found


_CHOICES = _choices()


def decode_command(name: str, payload: bytes | bytearray | memoryview | str) -> Command:
    """A typed command from the payload of ``cmd/<name>``, or ProtocolError naming the problem in one line.

    An empty payload is an empty object (every field at its default). Limits that depend on the robot's
    state (the lease, an e-stop, a carry gait's refusal) are the backend's to check."""
    decoder = _COMMAND_DECODERS.get(name)
    if decoder is None:
        raise ProtocolError(f"unknown command {name!r}: one of {', '.join(COMMAND_NAMES)}")
    raw = payload.encode() if isinstance(payload, str) else payload
    if len(raw) > MAX_COMMAND_BYTES:
        raise ProtocolError(f"{name} command is {len(raw)} bytes, more than the {MAX_COMMAND_BYTES} allowed")
    if not bytes(raw).strip():
        raw = b"{}"
    try:
        command = decoder.decode(raw)
    except (msgspec.DecodeError, RecursionError) as err:
        raise ProtocolError(_problem(f"{name} command", err, COMMAND_TYPES[name])) from None
    if name == "params" and not params_values(command):
        raise ProtocolError(f"params command: give at least one of {', '.join(GAIT_PARAM_NAMES)}")
    return command


def encode(message: Any) -> bytes:
    """Compact JSON bytes of a struct or of plain values (NaN is not JSON: it goes out as null)."""
    return _ENCODER.encode(message)


# --------------------------------------------------------------------------- backend -> client


class Reply(Struct, frozen=True, kw_only=True):
    """Base of messages from the backend: read as ``m.field``, ``m["field"]`` or ``m.get("field")``."""

    v: int = PROTOCOL_VERSION

    def __getitem__(self, name: str) -> Any:
        try:
            return getattr(self, name)
        except AttributeError:
            raise KeyError(name) from None

    def get(self, name: str, default: Any = None) -> Any:
        return getattr(self, name, default)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self.__struct_fields__


class BodyState(Reply, kw_only=True):
    pos_m: Vec3
    quat_wxyz: tuple[float, float, float, float]
    rpy_rad: Vec3
    vel_mps: Vec3
    angvel_rad_s: Vec3


class ActuatorState(Reply, kw_only=True):
    length_m: list[Vec3]  # (6, 3) per leg
    setpoint_m: list[Vec3]
    saturated: int  # actuators at the thrust limit this tick


class LegState(Reply, kw_only=True):
    leg: int  # 1..6
    phase: str  # stance, swing, held
    contact: bool
    force_n: Vec3
    force_filtered_z_n: float
    foot_planned_m: Vec3


class StabilityState(Reply, kw_only=True):
    margin: float
    margin_predicted: float
    zmp_m: Vec2 | None  # [x, y] (eq 24), None with less than one foot loaded
    zmp_predicted_m: Vec2 | None
    zmp_multibody_m: Vec2 | None  # eq 23 from the simulator
    support_polygon_m: list[Vec2]  # counter-clockwise vertices of the feet in contact
    total_force_n: float
    cog_m: Vec3


class Velocity(Reply, kw_only=True):
    vx_mps: float
    vy_mps: float
    yaw_rate_rad_s: float


class LidarStatus(Reply, kw_only=True):
    sweeping: bool
    progress: float


class RecordingStatus(Reply, kw_only=True):
    file: str  # the file's name (in the backend's recording folder, or its --record path)
    since_s: float  # wall time since it started [s]
    bytes: int  # written so far
    toggled: bool  # started by a record command (a record stop ends it), not by --record


class State(Reply, kw_only=True):
    """The ``state`` message, at the state rate (docs/protocol.md "State")."""

    robot_id: str
    seq: int
    t_s: float
    wall_s: float  # backend clock when the state was made [s since the epoch]
    body: BodyState
    actuators: ActuatorState
    legs: list[LegState]
    stability: StabilityState
    gait: str
    operator_gait: str
    adapting: bool
    estop: bool
    command: Velocity  # as the planner applies it to the current step
    speed_mps: float
    step_index: int
    links: list[list[float]]  # (n, 7): position [m] and quaternion wxyz per link, description order
    rtf: float | None = None  # simulated seconds per wall second over the last second
    deadline_misses: int = 0
    late_ticks: float = 0.0  # share of the last second's ticks that ended more than a tick late
    slow: bool = False  # the loop runs below real time (its events say when it turns slow and back)
    dropped_s: float = 0.0  # wall time dropped by stalls since the start, never simulated in a burst
    lease_holder: str | None = None
    intake: dict[str, int] = {}
    lidar: LidarStatus | None = None
    recording: RecordingStatus | None = None  # None: nothing records
    velocity_stamp_s: float | None = None  # the stamp_s of the last velocity command applied
    velocity_request: Velocity | None = None


class Event(Reply, kw_only=True):
    """The ``events`` message: gait changes, refusals, warnings, progress (``kind`` says which)."""

    t_s: float
    wall_s: float
    kind: str
    message: str
    operator: str | None = None
    command: str | None = None
    stage: str | None = None
    count: int | None = None
    counts: dict[str, int] | None = None

    def get(self, name: str, default: Any = None) -> Any:
        """As a v1 event dictionary: a field that is None was not sent."""
        value = getattr(self, name, None)
        return default if value is None else value

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and getattr(self, name, None) is not None


class LidarPoints(Reply, kw_only=True):
    """The ``lidar`` message: world-frame points (count, 3) as little-endian float32, base64."""

    t_s: float
    count: int
    sweep_progress: float
    dtype: Literal["<f4"]
    points_b64: str


class CommandReply(Reply, kw_only=True):
    """What the backend tells one sender alone, on its ``reply/<sender>`` key: a refusal's full reason, or the
    outcome of its terrain command (the events stream carries a short line)."""

    accepted: bool
    command: str | None = None  # the command it answers
    reason: str | None = None  # why it was refused
    name: str | None = None  # the terrain's
    overview: Any = None  # a refused terrain's overview (docs/protocol.md "terrain")


BACKEND_TYPES: dict[str, type[Reply]] = {"state": State, "event": Event, "lidar": LidarPoints, "reply": CommandReply}
_BACKEND_DECODERS = {what: msgspec.json.Decoder(cls) for what, cls in BACKEND_TYPES.items()}


def decode_backend(what: str, payload: bytes | bytearray | memoryview) -> Any:
    """A ``state``, ``event``, ``lidar`` or ``reply`` message as its struct, or ProtocolError in one line."""
    try:
        return _BACKEND_DECODERS[what].decode(payload)
    except (msgspec.DecodeError, RecursionError) as err:
        raise ProtocolError(_problem(what, err)) from None


def json_schema() -> dict[str, Any]:
    """The JSON Schema of every command and backend message (``$defs`` by struct name)."""
    types = [*COMMAND_TYPES.values(), *BACKEND_TYPES.values()]
    _, defs = msgspec.json.schema_components(types, ref_template="#/$defs/{name}")
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "$defs": defs}


if __name__ == "__main__":  # python -m backend.wire.messages > docs/protocol-schema.json
    import json

    print(json.dumps(json_schema(), indent=1, sort_keys=True))
