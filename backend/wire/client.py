"""A client's link to one robot over Zenoh: state, events, liveliness, commands and queries.

Used by the teleop terminal, the console and the tests; any other client can be
written from ``docs/protocol.md`` alone. Callbacks run on Zenoh's threads and
only store what arrived (the newest state, a bounded list of events, the
backend's liveliness); readers take it from the properties.
"""

from __future__ import annotations

import collections
import json
import threading
import time
import urllib.parse
import uuid
from collections.abc import Callable
from typing import Any

import zenoh

from backend.wire import protocol
from backend.wire.link import LinkOptions, open_session
from backend.wire.messages import CommandReply, Event, State
from backend.wire.protocol import Keys, ProtocolError

QUERY_TIMEOUT_S = 3.0
MAX_LIDAR_POINTS = 100_000  # a sweep of the bundled terrains returns 25-45 k


def publisher_options(name: str) -> dict[str, Any]:
    """Zenoh options of the publisher of command ``name``: commands block rather than drop under congestion;
    an e-stop also goes at the top priority and express (not batched), ahead of anything queued on the link."""
    options: dict[str, Any] = {"congestion_control": zenoh.CongestionControl.BLOCK}
    if name == "estop":
        options |= {"priority": zenoh.Priority.REAL_TIME, "express": True}
    return options


class QueryError(RuntimeError):
    """A query that got no reply, or an error reply (the text says which and why; ``body`` is the error
    reply's whole message, e.g. a terrain refusal's ``overview``)."""

    def __init__(self, message: str, body: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.body = body or {}


def _selector(params: dict[str, Any]) -> str:
    return ";".join(f"{k}={urllib.parse.quote(str(v), safe='')}" for k, v in params.items())


class RobotClient:
    """``with RobotClient(link, "hexapod") as robot: robot.send("velocity", vx_mps=0.1)``.

    Commands go out under ``cmd/<sender>/``: the sender is the link's user when it
    authenticates (the backend and router let it put nowhere else), otherwise
    ``operator`` (unauthenticated, a name is only a claim). A console passes
    ``user=`` to send for one of its own logged-in users ("alice via console").
    """

    def __init__(
        self,
        link: LinkOptions,
        robot_id: str = "hexapod",
        *,
        operator: str | None = None,
        on_state: Callable[[State], None] | None = None,
        events_kept: int = 200,
    ) -> None:
        self.keys = Keys(robot_id)
        self.operator = protocol.check_name(link.user or operator or f"client-{uuid.uuid4().hex[:8]}", "sender")
        self._on_state = on_state
        self._state: State | None = None
        self._state_received_s = 0.0
        self.states_received = 0
        # events, and what came on this sender's own reply key: the newest ``events_kept`` of each, and counts
        self._kept: dict[str, collections.deque[Any]] = {
            "event": collections.deque(maxlen=events_kept),
            "reply": collections.deque(maxlen=events_kept),
        }
        self._received = {"event": 0, "reply": 0}
        self._lidar_points: collections.deque[Any] = collections.deque()
        self._lidar_progress = 0.0
        self.lidar_messages = 0
        self.decode_errors = 0  # backend messages that did not decode (see last_decode_error)
        self.last_decode_error: str | None = None
        self._online = threading.Event()
        self._changed = threading.Condition()
        self.unanswered = 0  # queries zenoh ended unanswered before their timeout (each asked once more)
        self._session = open_session(link)
        try:
            self._subscribers = [
                self._session.declare_subscriber(self.keys.state, self._state_arrived),
                self._session.declare_subscriber(self.keys.events, self._event_arrived),
                self._session.liveliness().declare_subscriber(self.keys.alive, self._liveliness, history=True),
                self._session.declare_subscriber(self.keys.lidar, self._lidar_arrived),
                self._session.declare_subscriber(f"{self.keys.reply(self.operator)}/**", self._reply_arrived),
            ]
            self._publishers: dict[tuple[str, str | None], zenoh.Publisher] = {}
            self._max_upload_bytes: int | None = None  # the backend's, asked at the first upload
            self._upload_part_bytes = 0  # ... and its part size (larger uploads go in parts)
        except BaseException:
            self._session.close()
            raise

    def __enter__(self) -> RobotClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._session is None:
            return
        for sub in self._subscribers:
            sub.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        self._session.close()
        self._session = None  # type: ignore[assignment]

    # ------------------------------------------------------------ callbacks (Zenoh threads)

    def _decoded(self, what: str, sample: zenoh.Sample) -> Any:
        """The sample as its struct (:func:`backend.wire.messages.decode_backend`), or None (counted)."""
        try:
            return protocol.decode_backend(what, sample.payload.to_bytes())
        except ProtocolError as err:
            self.decode_errors += 1
            self.last_decode_error = str(err)  # a changed or missing field (fields a newer backend adds are ignored)
            return None

    def _state_arrived(self, sample: zenoh.Sample) -> None:
        if (state := self._decoded("state", sample)) is None:
            return
        with self._changed:
            self._state, self._state_received_s = state, time.monotonic()
            self.states_received += 1
            self._changed.notify_all()
        if self._on_state is not None:
            self._on_state(state)

    def _lidar_arrived(self, sample: zenoh.Sample) -> None:
        if (message := self._decoded("lidar", sample)) is None:
            return
        try:
            points = protocol.decode_floats(message.points_b64, (message.count, 3))
        except ProtocolError as err:
            self.decode_errors, self.last_decode_error = self.decode_errors + 1, str(err)
            return
        with self._changed:
            if message.sweep_progress < self._lidar_progress:  # a new sweep
                self._lidar_points.clear()
            self._lidar_progress = message.sweep_progress
            self._lidar_points.append(points)
            while sum(len(p) for p in self._lidar_points) > MAX_LIDAR_POINTS and len(self._lidar_points) > 1:
                self._lidar_points.popleft()
            self.lidar_messages += 1

    def lidar_points(self) -> Any:
        """The points of the latest LIDAR sweep so far (k, 3) [m], at most MAX_LIDAR_POINTS."""
        import numpy as np

        with self._changed:
            return np.concatenate(self._lidar_points) if self._lidar_points else np.zeros((0, 3))

    def _event_arrived(self, sample: zenoh.Sample) -> None:
        self._keep("event", sample)

    def _reply_arrived(self, sample: zenoh.Sample) -> None:
        self._keep("reply", sample)

    def _keep(self, what: str, sample: zenoh.Sample) -> None:
        if (message := self._decoded(what, sample)) is None:
            return
        with self._changed:
            self._kept[what].append(message)
            self._received[what] += 1
            self._changed.notify_all()

    def _after(self, what: str, count: int) -> list[Any]:
        with self._changed:
            new = self._received[what] - count
            return list(self._kept[what])[-new:] if new > 0 else []

    def _liveliness(self, sample: zenoh.Sample) -> None:
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self._online.set()
            else:
                self._online.clear()
            self._changed.notify_all()

    # ------------------------------------------------------------ reading

    @property
    def online(self) -> bool:
        """The backend's liveliness token is present."""
        return self._online.is_set()

    @property
    def state(self) -> State | None:
        """The newest state message, or None before the first."""
        return self._state

    @property
    def state_age_s(self) -> float:
        return time.monotonic() - self._state_received_s if self._state is not None else float("inf")

    def events(self) -> list[Event]:
        return list(self._kept["event"])

    @property
    def events_received(self) -> int:
        """Events seen since the start (:meth:`events` keeps the newest ``events_kept``)."""
        return self._received["event"]

    @property
    def replies_received(self) -> int:
        """Messages seen on this sender's own reply key (``reply/<sender>``) since the start."""
        return self._received["reply"]

    def replies_after(self, count: int) -> list[CommandReply]:
        """What the backend told this sender alone (``reply/<sender>``) after the first ``count`` of
        :attr:`replies_received`: refusals with their full reasons, terrain commands' outcomes."""
        return self._after("reply", count)

    def events_after(self, count: int) -> list[Event]:
        """The events that arrived after the first ``count`` (``count`` from :attr:`events_received`)."""
        return self._after("event", count)

    def wait_for(self, predicate: Callable[[RobotClient], bool], timeout_s: float) -> bool:
        """Block until ``predicate(self)`` holds (re-checked on every arrival) or the timeout passes."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not predicate(self):
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return False
                self._changed.wait(timeout=min(remaining, 0.1))
        return True

    # ------------------------------------------------------------ commanding

    def send(self, name: str, user: str | None = None, **fields: Any) -> None:
        """Put a command (checked locally first: ProtocolError for one the backend would refuse to parse).
        ``user``: a console's logged-in user it sends for."""
        payload = protocol.command_payload(name, **fields)
        self.send_raw(name, payload, user)

    def send_raw(self, name: str, payload: bytes, user: str | None = None) -> None:
        """Put bytes on ``cmd/<sender>[/<user>]/<name>`` unchecked (tests use it to send garbage)."""
        publisher = self._publishers.get((name, user))
        if publisher is None:
            publisher = self._session.declare_publisher(
                self.keys.cmd(name, self.operator, user), **publisher_options(name)
            )
            self._publishers[(name, user)] = publisher
        publisher.put(payload)

    def upload_terrain(self, content: bytes, name: str, params: dict[str, Any] | None = None, *,
                       user: str | None = None, timeout_s: float = QUERY_TIMEOUT_S) -> dict[str, Any]:  # fmt: skip
        """Send a terrain file to ``terrain/<sender>[/<user>]``, in parts of the backend's ``upload_part_bytes``
        when larger; the reply, or QueryError with the refusal (an upload over the backend's limit before it is
        sent). ``params``: selector parameters (docs/protocol.md "terrain"), e.g. x_m, y_m, yaw_rad, roi.
        ``timeout_s`` applies to each part."""
        params = {"name": name, **(params or {})}
        self._check_upload_size(f"terrain upload {name}", len(content))
        key = self.keys.terrain(self.operator, user)
        part = self._upload_part_bytes
        if not part or len(content) <= part:
            return self._get(f"{key}?{_selector(params)}", "terrain", content, timeout_s)
        view, reply = memoryview(content), {}
        for offset in range(0, len(content), part):  # in parts, each answered before the next (the last: the load)
            fields = {**params, "size": len(content), "offset": offset}
            chunk = bytes(view[offset : offset + part])
            reply = self._get(f"{key}?{_selector(fields)}", "terrain", chunk, timeout_s)
        return reply

    def _check_upload_size(self, what: str, size: int) -> None:
        """QueryError for an upload over the backend's limit: zenoh would drop it unanswered as it arrives."""
        if self._max_upload_bytes is None:
            config = self.query("config")
            self._max_upload_bytes = int(config.get("max_upload_bytes") or 0)
            self._upload_part_bytes = int(config.get("upload_part_bytes") or 0)  # 0: a backend that takes it whole
        if self._max_upload_bytes and size > self._max_upload_bytes:
            raise QueryError(f"{what}: {size:,} bytes is over the backend's {self._max_upload_bytes:,} byte limit")

    def access(self, timeout_s: float = QUERY_TIMEOUT_S) -> dict[str, Any] | None:
        """This sender's role as the listener that checked its password tells it (``role``, ``may_command``);
        None when nobody answers (no authentication: anyone may command)."""
        try:
            return self._get(self.keys.access_of(self.operator), "access", None, timeout_s)
        except QueryError:
            return None

    def replay_control(self, action: str, **fields: Any) -> None:
        """Pause, play, seek (``t_s``) or set the speed (``speed``) of a replay (docs/protocol.md "Replay");
        a live backend ignores it."""
        self._session.put(f"{self.keys.root}/replay/control", protocol.encode({"action": action, **fields}))

    def drive(self, vx_mps: float = 0.0, vy_mps: float = 0.0, yaw_rate_rad_s: float = 0.0) -> None:
        self.send("velocity", vx_mps=vx_mps, vy_mps=vy_mps, yaw_rate_rad_s=yaw_rate_rad_s, stamp_s=time.time())

    def query(self, what: str, payload: bytes | None = None, timeout_s: float = QUERY_TIMEOUT_S) -> dict[str, Any]:
        """Ask a queryable (``config``, ``description``, ``map``); QueryError if no or an error reply."""
        return self._get(f"{self.keys.root}/{what}", what, payload, timeout_s)

    def _get(self, key: str, what: str, payload: bytes | None, timeout_s: float) -> dict[str, Any]:
        """The decoded ok reply, or QueryError with the error reply's reason or why none came. A query that
        zenoh ends unanswered before its timeout is asked once more while the backend is online, within the
        same timeout; :attr:`unanswered` counts them (docs/performance.md, "CI's missing 200 MB reply")."""
        # The ZBytes is made here, not inside get(), whose conversion holds the GIL far longer (this client's
        # state callbacks wait behind it). BLOCK, not zenoh's default DROP: a reply has its query's QoS, and
        # under DROP a reply or an upload's fragment meeting a full link queue is dropped.
        t0 = time.monotonic()
        body = None if payload is None else zenoh.ZBytes(payload)
        for attempt in range(2):
            left_s = max(0.1, timeout_s - (time.monotonic() - t0))
            for reply in self._session.get(
                key, payload=body, timeout=left_s, congestion_control=zenoh.CongestionControl.BLOCK
            ):
                if reply.ok is not None:
                    return protocol.decode(reply.ok.payload.to_bytes(), what)
                raise self._error_reply(what, reply.err.payload.to_bytes(), timeout_s)
            waited_s = time.monotonic() - t0
            if waited_s >= timeout_s - 1.0:
                break
            self.unanswered += 1
            if attempt == 1 or not self.wait_for(lambda c: c.online, max(0.0, timeout_s - waited_s - 1.0)):
                ended = f"the query ended unanswered after {waited_s:.1f} s (the backend is gone, or its link dropped)"
                raise QueryError(f"{what}: no reply from robot {self.keys.robot_id!r}: {ended}")
        raise QueryError(f"{what}: no reply from robot {self.keys.robot_id!r} within {timeout_s:g} s")

    def _error_reply(self, what: str, raw: bytes, timeout_s: float) -> QueryError:
        if raw == b"Timeout":  # zenoh's own, at the query's timeout
            return QueryError(f"{what}: no reply from robot {self.keys.robot_id!r} within {timeout_s:g} s")
        try:
            detail = json.loads(raw)
        except (ValueError, UnicodeDecodeError):
            detail = {"reason": raw.decode(errors="replace")}
        body = detail if isinstance(detail, dict) else {"reason": str(detail)}
        return QueryError(f"{what}: {body.get('reason', detail)}", body)
