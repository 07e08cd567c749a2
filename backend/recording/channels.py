"""The channels of a recording: topic, schema and encoding of each (docs/protocol.md "Recordings").

Our own messages are JSON (``message_encoding="json"``) with a JSON Schema taken from their msgspec
definition (:func:`msgspec.json.schema`, the same definitions as docs/protocol-schema.json); the
bytes are those the backend put on Zenoh, unchanged. Messages without a struct of their own
(``config``, ``description``, ``map``) carry an object schema that names their section of
docs/protocol.md. Foxglove's well-known messages are protobuf, with the schema (a FileDescriptorSet)
exactly as ``foxglove-sdk`` gives it: the SDK ships those types and their protobuf schemas, not JSON
ones, and Foxglove and Lichtblick decode them natively.

Records that exist only in recordings: :class:`CommandRecord` (every command that reached the loop, who
sent it, accepted or not and why), :class:`ReplyRecord` (what a sender was told alone) and
:class:`StabilityPlot` (margin, ZMP and foot forces as flat fields, for plots).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import msgspec
from msgspec import Struct

from backend.wire import messages

PROTOCOL_VERSION = messages.PROTOCOL_VERSION
PROFILE = ""  # no ROS profile: plain JSON and protobuf channels
METADATA_NAME = "hexapod"  # the metadata record: robot id, protocol version, what recorded it
SUMMARY_NAME = "hexapod.recording"  # written when a file is finished: messages written and dropped


class Topic(StrEnum):
    """Every topic a recording may have."""

    STATE = "/state"
    EVENTS = "/events"
    LIDAR = "/lidar"
    COMMANDS = "/commands"
    REPLIES = "/replies"
    CONFIG = "/config"
    DESCRIPTION = "/description"
    MAP = "/map"
    MAP_LIDAR = "/map_lidar"
    STABILITY = "/stability"
    TF = "/tf"
    LIDAR_CLOUD = "/lidar_cloud"
    TERRAIN_CLOUD = "/terrain_cloud"
    ROBOT_SCENE = "/robot_scene"


# what a replay serves as a backend would (the rest is for viewers: Foxglove, the mcap tools)
REPLAYED = frozenset({Topic.STATE, Topic.EVENTS, Topic.LIDAR, Topic.CONFIG, Topic.DESCRIPTION, Topic.MAP,
                      Topic.MAP_LIDAR})  # fmt: skip
# latched: the newest is rewritten at the start of every rotated file, so each file stands alone
LATCHED = (Topic.CONFIG, Topic.DESCRIPTION, Topic.MAP, Topic.MAP_LIDAR, Topic.ROBOT_SCENE, Topic.TERRAIN_CLOUD)


class CommandRecord(Struct, frozen=True, kw_only=True):
    """A command that reached the backend's loop: its key and bytes as they came, who sent it (from the
    key), and whether it was applied; a refusal's ``reason`` is the one its sender was told."""

    v: int = PROTOCOL_VERSION
    t_s: float  # simulated time of the tick that took it
    wall_s: float
    key: str
    sender: str | None  # None: the key names no sender (then it was refused)
    command: str  # the command's name ("?" for a key that names none)
    payload: str  # the bytes as received (UTF-8, undecodable bytes replaced)
    accepted: bool
    reason: str | None = None


class ReplyRecord(Struct, frozen=True, kw_only=True):
    """A message the backend put on one sender's own reply key."""

    v: int = PROTOCOL_VERSION
    wall_s: float
    key: str
    reply: dict[str, Any]


class StabilityPlot(Struct, frozen=True, kw_only=True):
    """The stability observer's figures of one state message as flat fields (eqs 23-25)."""

    t_s: float
    margin: float
    margin_predicted: float
    zmp_x_m: float | None
    zmp_y_m: float | None
    zmp_multibody_x_m: float | None
    zmp_multibody_y_m: float | None
    foot_force_z_n: list[float]  # legs 1..6, measured
    foot_force_filtered_z_n: list[float]
    contacts: int
    total_force_n: float


@dataclass(frozen=True)
class Channel:
    """One topic's schema: ``name``, ``encoding`` (``jsonschema`` | ``protobuf``), ``data``; and the
    message encoding of its messages."""

    topic: Topic
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str


def _json_schema(cls: type, title: str) -> bytes:
    schema = msgspec.json.schema(cls)
    schema["title"] = title
    return json.dumps(schema, sort_keys=True).encode()


def _object_schema(title: str, section: str) -> bytes:
    return json.dumps({"title": title, "type": "object", "description": f"docs/protocol.md, {section}"}).encode()


def _json(topic: Topic, name: str, data: bytes) -> Channel:
    return Channel(topic, name, "jsonschema", data, "json")


def _foxglove(topic: Topic, message_type: Any) -> Channel:
    schema = message_type.get_schema()
    return Channel(topic, schema.name, schema.encoding, bytes(schema.data), schema.encoding)


def channels() -> dict[Topic, Channel]:
    """Every channel, by topic (``backend.recording.writer.CHANNELS``; here the Foxglove SDK is imported
    only when asked, so the backend's publisher can name topics without loading it)."""
    import foxglove.messages as fox

    found = [
        _json(Topic.STATE, "hexapod.State", _json_schema(messages.State, "hexapod.State")),
        _json(Topic.EVENTS, "hexapod.Event", _json_schema(messages.Event, "hexapod.Event")),
        _json(Topic.LIDAR, "hexapod.LidarPoints", _json_schema(messages.LidarPoints, "hexapod.LidarPoints")),
        _json(Topic.COMMANDS, "hexapod.CommandRecord", _json_schema(CommandRecord, "hexapod.CommandRecord")),
        _json(Topic.REPLIES, "hexapod.ReplyRecord", _json_schema(ReplyRecord, "hexapod.ReplyRecord")),
        _json(Topic.STABILITY, "hexapod.StabilityPlot", _json_schema(StabilityPlot, "hexapod.StabilityPlot")),
        _json(Topic.CONFIG, "hexapod.Config", _object_schema("hexapod.Config", "Queries: config")),
        _json(Topic.DESCRIPTION, "hexapod.Description", _object_schema("hexapod.Description", "Queries: description")),
        _json(Topic.MAP, "hexapod.Map", _object_schema("hexapod.Map", "Queries: map")),
        _json(Topic.MAP_LIDAR, "hexapod.Map", _object_schema("hexapod.Map", "Queries: map")),
        _foxglove(Topic.TF, fox.FrameTransforms),
        _foxglove(Topic.LIDAR_CLOUD, fox.PointCloud),
        _foxglove(Topic.TERRAIN_CLOUD, fox.PointCloud),
        _foxglove(Topic.ROBOT_SCENE, fox.SceneUpdate),
    ]
    return {c.topic: c for c in found}
