"""The recording writer: messages handed over by any thread, written to MCAP by a thread of its own.

Contract:

- :meth:`Recorder.put`, :meth:`Recorder.command` and :meth:`Recorder.reply` only append a tuple to a bounded
  deque (well under 10 us; safe from the 2 ms tick). A full queue drops the message and counts it
  (:attr:`Recorder.dropped`), never blocks, unless the recorder was made with ``block=True`` (headless
  scenarios, which have no real-time tick: nothing is lost there).
- The writer thread decodes what it needs and adds the derived Foxglove messages
  (:mod:`backend.recording.foxglove`) one message at a time, letting go of the GIL after each (so the tick
  waits for it at most one message's work, ~0.3 ms for a state's frame transforms), and writes with the
  ``mcap`` package: zstd chunks of at most ``chunk_bytes``, each chunk finished and the file flushed at least
  every ``flush_s``, so a process killed at any moment (``kill -9``) leaves a file readable up to its last
  complete chunk (:mod:`backend.recording.reader`).
- Rotation: when a file passes ``max_bytes`` or spans ``max_s`` of log time it is finished and the next one
  begins (``run.mcap``, ``run-2.mcap``, ``run-3.mcap`` ...), starting with the newest config, description and
  maps, so every file replays on its own.
- A disk error stops the recording with one line on stderr; the caller's process goes on.
"""

from __future__ import annotations

import collections
import json
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.writer import CompressionType, Writer

from backend.recording import foxglove
from backend.recording.channels import (
    LATCHED,
    METADATA_NAME,
    PROFILE,
    SUMMARY_NAME,
    CommandRecord,
    ReplyRecord,
    Topic,
    channels,
)
from backend.recording.tap import Tap
from backend.wire import protocol
from backend.wire.protocol import Keys, ProtocolError

MIB = 1024 * 1024
_COMMAND, _REPLY = "command", "reply"  # queue items that are not yet messages
CHANNELS = channels()


@dataclass(frozen=True, kw_only=True)
class RecordingLimits:
    """How large a file grows, and how the writer buffers."""

    max_bytes: int | None = 512 * MIB  # rotate past this size (None: never)
    max_s: float | None = None  # rotate past this much log time (None: never)
    queue_size: int = 8192  # messages waiting for the writer; beyond: dropped and counted
    chunk_bytes: int = 512 * 1024  # uncompressed bytes of one chunk
    flush_s: float = 1.0  # a chunk is finished and the file flushed at least this often

    def __post_init__(self) -> None:
        if self.max_bytes is not None and self.max_bytes < MIB:
            raise ValueError(f"a recording's size limit must be at least 1 MiB, got {self.max_bytes} bytes")
        if self.max_s is not None and not 1.0 <= self.max_s <= 7 * 86400:
            raise ValueError(f"a recording's duration limit must be in [1 s, 7 days], got {self.max_s} s")
        if self.queue_size < 16 or self.chunk_bytes < 1024 or not 0.05 <= self.flush_s <= 60.0:
            raise ValueError("queue_size >= 16, chunk_bytes >= 1024 and flush_s in [0.05, 60] s")


def rotated_path(path: Path, index: int) -> Path:
    """The ``index``-th file (1-based) of a recording to ``path``: the path itself, then ``<stem>-<index>``."""
    return path if index == 1 else path.with_name(f"{path.stem}-{index}{path.suffix}")


class _File:
    """One open MCAP file with every channel registered."""

    def __init__(self, path: Path, metadata: dict[str, str], limits: RecordingLimits) -> None:
        self.path = path
        self._stream: BinaryIO = path.open("wb")
        self.writer = Writer(self._stream, chunk_size=limits.chunk_bytes, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library="hexapod-rescue")
        self.writer.add_metadata(METADATA_NAME, metadata)
        self.channel_ids: dict[Topic, int] = {}
        schema_ids: dict[tuple[str, bytes], int] = {}
        for topic, ch in CHANNELS.items():
            key = (ch.schema_name, ch.schema_data)
            if key not in schema_ids:
                schema_ids[key] = self.writer.register_schema(ch.schema_name, ch.schema_encoding, ch.schema_data)
            self.channel_ids[topic] = self.writer.register_channel(topic.value, ch.message_encoding, schema_ids[key])
        self.first_ns: int | None = None
        self.messages = 0

    def write(self, topic: Topic, data: bytes, ns: int) -> None:
        if self.first_ns is None:
            self.first_ns = ns
        self.writer.add_message(
            self.channel_ids[topic], log_time=ns, data=data, publish_time=ns, sequence=self.messages
        )
        self.messages += 1

    @property
    def size_bytes(self) -> int:
        return self._stream.tell()

    def flush(self) -> None:
        self.writer.flush()

    def finish(self, summary: dict[str, str]) -> None:
        self.writer.add_metadata(SUMMARY_NAME, summary)
        self.writer.finish()
        self._stream.close()


class Recorder(Tap):
    """``with Recorder(path, robot_id=..., source="backend") as rec: rec.put(Topic.STATE, data)``."""

    def __init__(self, path: Path, *, robot_id: str, source: str, limits: RecordingLimits | None = None,
                 block: bool = False) -> None:  # fmt: skip
        self.path = Path(path)
        self.limits = limits or RecordingLimits()
        self._keys = Keys(robot_id)
        self._metadata = {"robot_id": robot_id, "protocol_version": str(protocol.PROTOCOL_VERSION), "source": source,
                          "started_wall_s": f"{time.time():.3f}"}  # fmt: skip
        self._block = block
        self._queue: collections.deque[tuple[int, Any, Any]] = collections.deque()
        self._drop_lock = threading.Lock()
        self.dropped = 0  # messages a full queue refused
        self.written = 0  # messages written, the derived Foxglove ones included
        self.failed: str | None = None  # why the recording stopped early (a disk error), or None
        self.writer_cpu_s = 0.0  # CPU time of the writer thread so far
        self.files: list[Path] = []
        self.bytes_written = 0  # over all its files, as of the writer thread's last message (a plain read)
        self._finished_bytes = 0  # of the files finished before the current one
        self._latched: dict[Topic, tuple[int, bytes]] = {}
        self._link_names: list[str] = []
        self._closed = threading.Event()
        self._file = self._open_next()  # here, so a path that cannot be written fails at once
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ producers (any thread)

    def put(self, topic: Topic, data: bytes, ns: int | None = None) -> None:
        """A message as it went out (its bytes), logged at ``ns`` [ns since the epoch; default now]."""
        self._offer((time.time_ns() if ns is None else ns, topic, data))

    def command(self, key: str, payload: bytes, accepted: bool, reason: str | None, t_s: float,
                ns: int | None = None) -> None:  # fmt: skip
        """A command the loop took: applied (``accepted``) or refused with ``reason``."""
        self._offer((time.time_ns() if ns is None else ns, _COMMAND, (key, payload, accepted, reason, t_s)))

    def reply(self, key: str, body: dict[str, Any]) -> None:
        """What went to one sender alone on ``key``."""
        self._offer((time.time_ns(), _REPLY, (key, body)))

    def _offer(self, item: tuple[int, Any, Any]) -> None:
        if len(self._queue) < self.limits.queue_size:
            self._queue.append(item)
            return
        if self._block and not self._closed.is_set():
            while len(self._queue) >= self.limits.queue_size and self._thread.is_alive():
                time.sleep(0.001)
            self._queue.append(item)
            return
        with self._drop_lock:
            self.dropped += 1

    # ------------------------------------------------------------ lifecycle

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Write what is queued, finish the file (idempotent)."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._thread.join()

    # ------------------------------------------------------------ the writer thread

    def _open_next(self, ns: int = 0) -> _File:
        """The next file, starting with the latched messages (logged at ``ns``, when the file begins)."""
        path = rotated_path(self.path, len(self.files) + 1)
        path.parent.mkdir(parents=True, exist_ok=True)
        opened = _File(path, self._metadata | {"file_index": str(len(self.files) + 1)}, self.limits)
        self.files.append(path)
        for topic, (latched_ns, data) in self._latched.items():
            opened.write(topic, data, max(latched_ns, ns))
            self.written += 1
        return opened

    def _run(self) -> None:
        last_flush = time.monotonic()
        while True:
            closing = self._closed.is_set()
            while self._queue and self.failed is None:
                self._process(*self._queue.popleft())
                time.sleep(0)  # let a waiting tick take the GIL: the writer holds it one message at a time
            if self.failed is None and (closing or time.monotonic() - last_flush >= self.limits.flush_s):
                self._guarded(self._file.flush)
                last_flush = time.monotonic()
            self.writer_cpu_s = time.thread_time()
            if closing:
                break
            self._closed.wait(0.02)
        if self.failed is None:
            self._guarded(self._finish)

    def _finish(self) -> None:
        self._file.finish({"written": str(self.written), "dropped": str(self.dropped)})

    def _guarded(self, action: Any) -> None:
        try:
            action()
        except OSError as err:  # full disk, removed folder: stop recording, never the process
            self.failed = f"recording to {self._file.path} stopped: {err}"
            print(f"hexapod: warning: {self.failed}", file=sys.stderr, flush=True)

    def _process(self, ns: int, kind: Any, body: Any) -> None:
        try:
            messages = self._messages(ns, kind, body)
        except Exception:  # the writer thread must outlive any one bad message
            messages = []  # a message we cannot read is still written as it came, where it has a topic
            if isinstance(kind, Topic):
                messages = [(kind, body)]
        for topic, data in messages:
            if topic in LATCHED:
                self._latched[topic] = (ns, data)
            self._guarded(lambda t=topic, d=data: self._file.write(t, d, ns))
            self.written += 1
        if self.failed is None and self._rotation_due(ns):
            self._guarded(lambda: self._rotate(ns))
        if self.failed is None:
            self.bytes_written = self._finished_bytes + self._file.size_bytes

    def _rotation_due(self, ns: int) -> bool:
        f, limits = self._file, self.limits
        if limits.max_bytes is not None and f.size_bytes >= limits.max_bytes:
            return True
        return limits.max_s is not None and f.first_ns is not None and (ns - f.first_ns) / 1e9 >= limits.max_s

    def _rotate(self, ns: int) -> None:
        size = self._file.size_bytes
        self._finish()
        self._finished_bytes += size
        self._file = self._open_next(ns)

    def _messages(self, ns: int, kind: Any, body: Any) -> list[tuple[Topic, bytes]]:
        """The messages one queue item gives: itself, and what Foxglove shows of it."""
        if kind == _COMMAND:
            return [(Topic.COMMANDS, protocol.encode(self._command_record(ns, *body)))]
        if kind == _REPLY:
            key, reply = body
            return [(Topic.REPLIES, protocol.encode(ReplyRecord(wall_s=ns / 1e9, key=key, reply=reply)))]
        out = [(kind, body)]
        if kind is Topic.STATE:
            state = protocol.decode_backend("state", body)
            out.append((Topic.TF, foxglove.frame_transforms(state, self._link_names, ns).encode()))
            out.append((Topic.STABILITY, protocol.encode(foxglove.stability_plot(state))))
        elif kind is Topic.LIDAR:
            out.append((Topic.LIDAR_CLOUD, foxglove.lidar_cloud(protocol.decode_backend("lidar", body), ns).encode()))
        elif kind is Topic.DESCRIPTION:
            description = json.loads(body)
            self._link_names = [link["name"] for link in description.get("links", [])]
            out.append((Topic.ROBOT_SCENE, foxglove.robot_scene(description, ns).encode()))
        elif kind is Topic.MAP:
            cloud = foxglove.terrain_cloud(body, ns)
            if cloud is not None:
                out.append((Topic.TERRAIN_CLOUD, cloud.encode()))
        return out

    def _command_record(self, ns: int, key: str, payload: bytes, accepted: bool, reason: str | None,
                        t_s: float) -> CommandRecord:  # fmt: skip
        try:
            name, sender = self._keys.command_source(key)
        except ProtocolError:
            name, sender = "?", None
        text = bytes(payload).decode("utf-8", errors="replace")
        return CommandRecord(t_s=round(t_s, 4), wall_s=ns / 1e9, key=key, sender=sender, command=name, payload=text,
                             accepted=accepted, reason=reason)  # fmt: skip
