"""Reading a recording back for replay: the messages a backend serves, in log-time order.

The file is read as a stream (``mcap.stream_reader.StreamReader``, chunk CRCs checked), not through its
summary, so a file cut short (the recording process killed) still gives every message of its complete
chunks; :attr:`Recording.warning` then says where it ends. A file that is not a readable recording raises
:class:`RecordingError` with one line naming the file and the problem: empty, not MCAP, a header cut
short or damaged, no complete chunk, no state messages.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import InvalidMagic
from mcap.records import Channel, Footer, Header, Message, Metadata
from mcap.stream_reader import StreamReader

from backend.recording.channels import METADATA_NAME, REPLAYED, Topic

MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    """A file that cannot be replayed; the text (one line) names it and says why."""


@dataclass
class Recording:
    """What a replay serves: ``messages`` (log time [ns], topic, the bytes as they went out), in time order."""

    path: Path
    metadata: dict[str, str]
    messages: list[tuple[int, Topic, bytes]] = field(default_factory=list)
    warning: str | None = None  # the file was cut short: where it ends

    @property
    def robot_id(self) -> str:
        return self.metadata.get("robot_id", "hexapod")

    @property
    def start_ns(self) -> int:
        """Time 0 of the replay: the first state (what came before it, config and description, is served at once)."""
        return next(ns for ns, topic, _ in self.messages if topic is Topic.STATE)

    @property
    def duration_s(self) -> float:
        return max(0.0, (self.messages[-1][0] - self.start_ns) / 1e9)

    def count(self, topic: Topic) -> int:
        return sum(1 for _, t, _ in self.messages if t is topic)


def read_recording(path: Path) -> Recording:
    """The replayable messages of ``path``; RecordingError (one line) if it is not a readable recording."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(len(MAGIC))
            if not head:
                raise RecordingError(f"{path}: empty file, not an MCAP recording")
            if head != MAGIC[: len(head)] or len(head) < len(MAGIC):
                raise RecordingError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
            f.seek(0)
            return _read(path, StreamReader(f, validate_crcs=True))
    except OSError as err:
        raise RecordingError(f"{path}: cannot read: {err.strerror or err}") from None


def _read(path: Path, reader: StreamReader) -> Recording:
    recording = Recording(path, {})
    topics: dict[int, Topic | None] = {}
    records = iter(reader.records)
    try:
        first = next(records)
    except (InvalidMagic, StopIteration, Exception) as err:  # a header the reader cannot parse
        raise RecordingError(f"{path}: MCAP header cut short or damaged ({type(err).__name__})") from None
    if not isinstance(first, Header):
        raise RecordingError(f"{path}: MCAP file without a header record")
    complete = False
    try:
        for record in records:
            if isinstance(record, Channel):
                topics[record.id] = Topic(record.topic) if record.topic in REPLAYED else None
            elif isinstance(record, Message):
                topic = topics.get(record.channel_id)
                if topic is not None:
                    recording.messages.append((record.log_time, topic, record.data))
            elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                recording.metadata = dict(record.metadata)
            elif isinstance(record, Footer):
                complete = True
    except Exception as err:  # cut short or damaged past this point: what came before stands
        recording.warning = _truncated(path, recording, err)
    else:
        if not complete:
            recording.warning = _truncated(path, recording, None)
    if not recording.messages:
        raise RecordingError(f"{path}: no complete chunk of messages: nothing to replay")
    recording.messages.sort(key=lambda m: m[0])  # stable: messages of one instant keep their order
    if recording.count(Topic.STATE) == 0:
        raise RecordingError(f"{path}: no state messages: not a hexapod recording")
    return recording


def _truncated(path: Path, recording: Recording, err: Exception | None) -> str:
    how = f" ({type(err).__name__})" if err is not None else ""
    span = f"{recording.duration_s:.1f} s" if recording.count(Topic.STATE) else "no state"
    return f"{path} is cut short{how}: replaying its complete chunks ({span})"
