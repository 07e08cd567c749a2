"""``hexapod replay``: a recording served over Zenoh as a backend would, read-only (docs/protocol.md "Replay").

The replay declares what a backend declares under ``hexapod/<id>/``: the ``alive`` token, ``state``,
``events`` and ``lidar`` puts (the recorded bytes, unchanged, spaced as they were recorded divided by the
speed), the ``config``, ``description`` and ``map`` queryables (each the newest recorded at the replay's
position; ``config`` and ``description`` gain ``"replay": {...}``, ``config.commands`` is empty), and the
command and terrain-upload keys, where every command and upload is refused with a reason naming the
replay: a ``refused`` event and the sender's reply key, as a backend's refusal (at most
:data:`REFUSALS_PER_S` a second per sender; the rest are counted). Nothing a client sends changes what is
replayed, except the replay's own control key ``replay/control`` (pause, play, seek, speed), whose position
goes out on ``replay/status``.

Zenoh callbacks only enqueue; one loop thread publishes, on a clock that maps wall time to recording time.
"""

from __future__ import annotations

import bisect
import collections
import json
import threading
import time
from dataclasses import dataclass
from typing import Any, Literal

import msgspec
import zenoh

from backend.recording.channels import Topic
from backend.recording.reader import Recording
from backend.wire import protocol
from backend.wire.link import LinkOptions, open_session
from backend.wire.protocol import Keys, ProtocolError

V = protocol.PROTOCOL_VERSION
REFUSALS_PER_S = 5  # per sender, as the backend's refusal events
INBOX_SIZE = 1024  # commands waiting for the loop (newest kept)
IDLE_S = 0.01  # the loop wakes at least this often to answer commands
STATUS_PERIOD_S = 0.25
PAUSED_REPEAT_S = 0.2  # paused, the last state goes out again this often (clients take silence for a dead link)
SERVED = {Topic.CONFIG, Topic.DESCRIPTION, Topic.MAP, Topic.MAP_LIDAR}


@dataclass(frozen=True, kw_only=True)
class ReplayOptions:
    speed: float = 1.0  # recording seconds per wall second
    from_s: float = 0.0  # where to start, seconds into the recording
    robot_id: str | None = None  # serve as this robot (None: the recorded id)
    exit_at_end: bool = False  # else stay online, paused at the end
    paused: bool = False  # start paused (a ``play`` on ``replay/control`` starts it)


class ReplayControl(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """A put on ``replay/control``: ``pause``, ``play``, ``seek`` (to ``t_s`` into the recording) or ``speed``."""

    action: Literal["pause", "play", "seek", "speed"]
    t_s: float | None = None
    speed: float | None = None
    v: int = V


class PlaybackClock:
    """Recording time [s from its start] as a function of wall time: anchored at each play, pause, seek or
    speed change (so nothing drifts: each message is due at its own time, not after the previous one)."""

    def __init__(self, speed: float, position_s: float) -> None:
        self.speed = speed
        self.paused = False
        self._anchor_s, self._anchor_wall = position_s, time.monotonic()

    def position_s(self) -> float:
        if self.paused:
            return self._anchor_s
        return self._anchor_s + (time.monotonic() - self._anchor_wall) * self.speed

    def _reanchor(self, position_s: float) -> None:
        self._anchor_s, self._anchor_wall = position_s, time.monotonic()

    def pause(self) -> None:
        self._reanchor(self.position_s())
        self.paused = True

    def play(self) -> None:
        self._reanchor(self.position_s())
        self.paused = False

    def seek(self, position_s: float) -> None:
        self._reanchor(position_s)

    def set_speed(self, speed: float) -> None:
        self._reanchor(self.position_s())
        self.speed = speed

    def wall_until(self, position_s: float) -> float:
        """Wall seconds until the clock reaches ``position_s`` (inf while paused)."""
        if self.paused:
            return float("inf")
        return (position_s - self.position_s()) / self.speed


class Replay:
    """``with Replay(recording, options, link) as r: r.run(stop)``."""

    def __init__(self, recording: Recording, options: ReplayOptions, link: LinkOptions) -> None:
        from backend.recording.cli import MAX_SPEED, MIN_SPEED  # the speed's bounds, defined once

        self._speed_bounds = (MIN_SPEED, MAX_SPEED)
        self.recording = recording
        self.options = options
        self.keys = Keys(options.robot_id or recording.robot_id)
        self.reason = f"this is a replay of {recording.path.name}: read-only, commands are refused"
        self._times_s = [(ns - recording.start_ns) / 1e9 for ns, _, _ in recording.messages]
        self._start_s = min(options.from_s, recording.duration_s)
        self._clock = PlaybackClock(options.speed, self._start_s)
        if options.paused:
            self._clock.pause()
        self._next = 0  # index of the next message to publish
        self._served: dict[Topic, bytes] = {}
        self._last_t_s = 0.0  # simulated time of the newest state replayed (for refusal events)
        self._last_state: bytes | None = None
        self._inbox: collections.deque[tuple[str, str, bytes]] = collections.deque(maxlen=INBOX_SIZE)
        self._refusals: dict[str, list[float]] = {}
        self.refused = 0  # commands and uploads refused
        self.published = 0
        self._session = open_session(link)
        try:
            s, k = self._session, self.keys
            self._state = s.declare_publisher(k.state, congestion_control=zenoh.CongestionControl.DROP)
            self._events = s.declare_publisher(k.events, congestion_control=zenoh.CongestionControl.BLOCK)
            self._lidar = s.declare_publisher(k.lidar, congestion_control=zenoh.CongestionControl.DROP)
            self._status = s.declare_publisher(f"{k.root}/replay/status")
            self._declared = [
                s.declare_subscriber(k.commands, lambda smp: self._enqueue("command", smp)),
                s.declare_subscriber(f"{k.root}/replay/control", lambda smp: self._enqueue("control", smp)),
                s.declare_queryable(k.config, lambda q: self._answer(q, Topic.CONFIG)),
                s.declare_queryable(k.description, lambda q: self._answer(q, Topic.DESCRIPTION)),
                s.declare_queryable(k.map, self._on_map_query),
                s.declare_queryable(k.terrain_uploads, self._on_upload),
            ]
            self._seek(self._start_s)
            self._token = s.liveliness().declare_token(k.alive)
        except BaseException:
            self._session.close()
            raise

    def __enter__(self) -> Replay:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._session is None:
            return
        self._token.undeclare()
        for declared in self._declared:
            declared.undeclare()
        self._session.close()
        self._session = None  # type: ignore[assignment]

    # ------------------------------------------------------------ zenoh callbacks: enqueue or answer from snapshots

    def _enqueue(self, what: str, sample: zenoh.Sample) -> None:
        self._inbox.append((what, str(sample.key_expr), sample.payload.to_bytes()))

    def _answer(self, query: zenoh.Query, topic: Topic) -> None:
        data = self._served.get(topic)
        if data is None:
            query.reply_err(protocol.encode({"v": V, "reason": f"{self.recording.path.name} has no {topic.value[1:]}"}))
        else:
            query.reply(query.key_expr, data)

    def _on_map_query(self, query: zenoh.Query) -> None:
        lidar = "source=lidar" in str(query.parameters)
        data = self._served.get(Topic.MAP_LIDAR if lidar else Topic.MAP)
        if data is None:
            query.reply_err(protocol.encode({"v": V, "reason": "no LIDAR sweep yet in the recording" if lidar
                                             else "no map in the recording"}))  # fmt: skip
        else:
            query.reply(query.key_expr, data)

    def _on_upload(self, query: zenoh.Query) -> None:
        query.reply_err(protocol.encode({"v": V, "accepted": False, "reason": self.reason}))
        self._inbox.append(("upload", str(query.key_expr), b""))  # the loop counts it and says so in events

    # ------------------------------------------------------------ the loop

    def run(self, stop: threading.Event) -> None:
        """Publish until ``stop`` (or the end, with ``exit_at_end``)."""
        times, n = self._times_s, len(self._times_s)
        self._clock.seek(self._clock.position_s() if self._clock.paused else self._start_s)  # time 0 is now
        at_end_said = False
        next_status = next_repeat = 0.0
        while not stop.is_set():
            self._drain_inbox()
            position = self._clock.position_s()
            while self._next < n and times[self._next] <= position:
                self._publish(*self.recording.messages[self._next][1:])
                self._next += 1
                next_repeat = time.monotonic() + PAUSED_REPEAT_S
            if self._clock.paused and self._last_state is not None and time.monotonic() >= next_repeat:
                self._state.put(self._last_state)  # the same bytes: the same seq, nothing new
                next_repeat = time.monotonic() + PAUSED_REPEAT_S
            if time.monotonic() >= next_status:
                self._put_status()
                next_status = time.monotonic() + STATUS_PERIOD_S
            if self._next >= n:
                if self.options.exit_at_end:
                    break
                if not at_end_said:
                    print(f"end of {self.recording.path.name} ({self.recording.duration_s:.1f} s): paused; "
                          "Ctrl-C stops", flush=True)  # fmt: skip
                    at_end_said = True
                    self._clock.seek(self.recording.duration_s)
                    self._clock.pause()
                stop.wait(IDLE_S)
                continue
            at_end_said = False
            stop.wait(max(0.0, min(IDLE_S, self._clock.wall_until(times[self._next]))))

    def _publish(self, topic: Topic, data: bytes) -> None:
        if topic is Topic.STATE:
            self._state.put(data)
            self.published += 1
            self._last_t_s, self._last_state = _t_s(data, self._last_t_s), data
        elif topic is Topic.EVENTS:
            self._events.put(data)
        elif topic is Topic.LIDAR:
            self._lidar.put(data)
        elif topic in SERVED:
            self._serve(topic, data)

    def _serve(self, topic: Topic, data: bytes) -> None:
        """The queryables' answer from now on; config and description say they come from a replay."""
        if topic in (Topic.CONFIG, Topic.DESCRIPTION):
            try:
                message = json.loads(data)
            except ValueError:
                message = None
            if isinstance(message, dict):
                message["robot_id"] = self.keys.robot_id
                message["replay"] = self.replay_info()
                if topic is Topic.CONFIG:
                    message.update(commands=[], terrain_upload=False, lidar_scan=False)
                data = protocol.encode(message)
        self._served[topic] = data

    def replay_info(self) -> dict[str, Any]:
        return {
            "file": self.recording.path.name,
            "recorded_robot_id": self.recording.robot_id,
            "duration_s": round(self.recording.duration_s, 3),
            "truncated": self.recording.warning is not None,
            "read_only": True,
        }

    def _seek(self, position_s: float) -> None:
        """Jump to ``position_s``: the queryables answer what was current there, the state there goes out; the
        next message is the first after it."""
        self._next = bisect.bisect_left(self._times_s, position_s)
        latest: dict[Topic, bytes] = {}
        state: bytes | None = None  # the last state before the position (one at it the loop puts itself)
        for _, topic, data in self.recording.messages[: self._next]:
            if topic is Topic.STATE:
                state = data
        for _, topic, data in self.recording.messages[: bisect.bisect_right(self._times_s, position_s)]:
            if topic in SERVED:
                latest[topic] = data
        for topic, data in latest.items():
            self._serve(topic, data)
        for topic in SERVED - latest.keys():  # a map loaded later is not yet known here
            if topic in self._served and topic in (Topic.MAP, Topic.MAP_LIDAR):
                del self._served[topic]
        self._clock.seek(position_s)
        if state is not None:
            self._publish(Topic.STATE, state)  # the state at the new position, at once (again while paused)

    def _put_status(self) -> None:
        clock = self._clock
        status = {
            "v": V,
            "file": self.recording.path.name,
            "position_s": round(clock.position_s(), 3),
            "duration_s": round(self.recording.duration_s, 3),
            "speed": clock.speed,
            "paused": clock.paused,
        }
        self._status.put(protocol.encode(status))

    # ------------------------------------------------------------ what clients send

    def _drain_inbox(self) -> None:
        while self._inbox:
            what, key, payload = self._inbox.popleft()
            if what == "control":
                self._control(payload)
            else:
                self._refuse(key, "terrain" if what == "upload" else None)

    def _control(self, payload: bytes) -> None:
        try:
            control = msgspec.json.decode(payload, type=ReplayControl)
        except msgspec.DecodeError as err:
            print(f"hexapod replay: control message refused: {err}", flush=True)
            return
        low, high = self._speed_bounds
        if control.action == "pause":
            self._clock.pause()
        elif control.action == "play":
            if self._next >= len(self._times_s):  # at the end: play again from the start
                self._seek(0.0)
            self._clock.play()
        elif control.action == "seek" and control.t_s is not None:
            self._seek(min(max(0.0, control.t_s), self.recording.duration_s))
        elif control.action == "speed" and control.speed is not None and low <= control.speed <= high:
            self._clock.set_speed(control.speed)
        self._put_status()

    def _refuse(self, key: str, name: str | None) -> None:
        """A command (or upload) refused: the reason to its sender alone and a ``refused`` event."""
        self.refused += 1
        try:
            if name is None:
                name, sender = self.keys.command_source(key)
            else:
                sender = self.keys.terrain_sender(key)
        except ProtocolError:
            return  # a key that names no sender: nobody to answer
        now = time.monotonic()
        recent = [t for t in self._refusals.get(sender, []) if now - t < 1.0]
        if len(recent) >= REFUSALS_PER_S:
            self._refusals[sender] = recent
            return
        self._refusals[sender] = [*recent, now]
        if name != "terrain":  # an upload's refusal is the query's reply
            reply = {"v": V, "accepted": False, "command": name, "reason": self.reason}
            try:
                self._session.put(self.keys.reply_to(sender), protocol.encode(reply))
            except ValueError:  # no reply key can name this sender: the event below still says it
                pass
        event = {"v": V, "t_s": self._last_t_s, "wall_s": time.time(), "kind": "refused",
                 "message": f"{name}: {self.reason}", "operator": sender, "command": name}  # fmt: skip
        self._events.put(protocol.encode(event))


def _t_s(state: bytes, default: float) -> float:
    try:
        return float(msgspec.json.decode(state, type=_Time).t_s)
    except msgspec.DecodeError:
        return default


class _Time(msgspec.Struct):
    t_s: float


def run_replay(recording: Recording, options: ReplayOptions, link: LinkOptions, stop: threading.Event) -> int:
    """Serve ``recording`` until ``stop`` (or its end with ``exit_at_end``); the exit code."""
    with Replay(recording, options, link) as replay:
        print(f"hexapod replay of {recording.path.name} ({recording.duration_s:.1f} s, robot "
              f"{replay.keys.robot_id!r}) at {options.speed:g}x from {options.from_s:g} s: {link.mode}, listen "
              f"{list(link.listen)}, connect {list(link.connect)}; Ctrl-C stops", flush=True)  # fmt: skip
        replay.run(stop)
    print(f"replayed {replay.published} states; refused {replay.refused} commands", flush=True)
    return 0
