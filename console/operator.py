"""One browser tab's operator: what it asks the robot to do, turned into a stream of commands.

Pure logic (no viser, no Zenoh): GUI callbacks set intents here, the console loop
calls :meth:`Operator.tick` at ``LOOP_HZ`` and sends what it returns. While the
operator drives, a velocity command goes out on every tick (>= 10 Hz: the
backend's deadman is 0.5 s); when driving ends one zero velocity follows; while
the operator holds the control lease and is idle, ``lease renew`` goes out about
once a second (docs/protocol.md "Control lease").
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from enum import Enum

# A held button repeats at 10 Hz and its release (the click on pointer-up) ends the intent at once. Without a
# release (the pointer capture lost) the intent lapses this long after the last repeat: long enough that a page
# starved by software WebGL on a loaded machine, whose repeats come seconds apart, still walks.
BUTTON_HOLD_S = 3.0
KEY_HOLD_S = 0.6  # a key's intent lapses this long after its last (auto-repeated) press, if no key-up came
LEASE_RENEW_S = 1.0


class Motion(Enum):
    """What a drive button or key asks for (body frame)."""

    FORWARD = (1, 0, 0)
    BACKWARD = (-1, 0, 0)
    LEFT = (0, 1, 0)
    RIGHT = (0, -1, 0)
    TURN_LEFT = (0, 0, 1)
    TURN_RIGHT = (0, 0, -1)


KEYS = {"W": Motion.FORWARD, "S": Motion.BACKWARD, "A": Motion.LEFT, "D": Motion.RIGHT,
        "Q": Motion.TURN_LEFT, "E": Motion.TURN_RIGHT}  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class Velocity:
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    yaw_rate_rad_s: float = 0.0

    @property
    def is_zero(self) -> bool:
        return self.vx_mps == 0.0 and self.vy_mps == 0.0 and self.yaw_rate_rad_s == 0.0


@dataclass(kw_only=True)
class DriveSettings:
    """Speeds a button or key drives at, and the latched (streamed) velocity; set by the sliders."""

    speed_mps: float = 0.15
    side_speed_mps: float = 0.08
    yaw_rate_rad_s: float = 0.3
    latched: Velocity = field(default_factory=Velocity)


@dataclass(frozen=True)
class Command:
    name: str
    fields: dict


class Operator:
    """Drive intents and the lease of one operator (thread-safe: callbacks write, the loop reads)."""

    def __init__(self, operator_id: str, user: str | None = None) -> None:
        """``operator_id``: who the backend says this is ("alice via console", in ``lease_holder`` and events);
        ``user``: the key chunk the console sends under for it (default ``operator_id``)."""
        self.operator_id = operator_id
        self.user = user or operator_id
        self.settings = DriveSettings()
        self._lock = threading.Lock()
        self._intents: dict[Motion, float] = {}  # motion -> expiry time [s, monotonic]
        self._latched_on = False
        self._was_driving = False
        self._last_sent_s = -math.inf
        self._pending: list[Command] = []

    # ------------------------------------------------------------ from callbacks

    def hold(self, motion: Motion, now_s: float, for_s: float = BUTTON_HOLD_S) -> None:
        """A drive button is (still) held, or a key was (auto-repeat) pressed."""
        with self._lock:
            self._intents[motion] = max(self._intents.get(motion, -math.inf), now_s + for_s)

    def release(self, motion: Motion) -> None:
        """A drive button was let go."""
        with self._lock:
            self._intents.pop(motion, None)

    def key(self, key: str, now_s: float) -> None:
        self.hold(KEYS[key], now_s, KEY_HOLD_S)

    def set_latched(self, on: bool) -> None:
        with self._lock:
            self._latched_on = on

    def stop(self) -> None:
        """Stop driving now: intents cleared, latch off (a zero velocity follows on the next tick)."""
        with self._lock:
            self._intents.clear()
            self._latched_on = False

    def send(self, name: str, **fields: object) -> None:
        """Queue a one-off command (gait, push, reset...) for the loop to send."""
        with self._lock:
            self._pending.append(Command(name, fields))

    @property
    def latched(self) -> bool:
        return self._latched_on

    # ------------------------------------------------------------ from the loop

    def velocity(self, now_s: float) -> Velocity | None:
        """The velocity to stream now, or None when not driving."""
        with self._lock:
            self._intents = {m: t for m, t in self._intents.items() if t > now_s}
            active = list(self._intents)
            latched = self._latched_on
        s = self.settings
        if not active:
            return s.latched if latched else None
        scale = (s.speed_mps, s.side_speed_mps, s.yaw_rate_rad_s)
        total = [sum(m.value[k] for m in active) * scale[k] for k in range(3)]
        return Velocity(vx_mps=total[0], vy_mps=total[1], yaw_rate_rad_s=total[2])

    def tick(self, now_s: float, lease_holder: str | None) -> list[Command]:
        """Commands to send this tick, in order."""
        with self._lock:
            out, self._pending = self._pending, []
        velocity = self.velocity(now_s)
        if velocity is not None:
            out.append(Command("velocity", _velocity_fields(velocity)))
            self._was_driving = True
        elif self._was_driving:
            out.append(Command("velocity", _velocity_fields(Velocity())))
            self._was_driving = False
        elif lease_holder == self.operator_id and now_s - self._last_sent_s >= LEASE_RENEW_S:
            out.append(Command("lease", {"action": "renew"}))
        if out:
            self._last_sent_s = now_s
        return out


def _velocity_fields(v: Velocity) -> dict:
    return {"vx_mps": v.vx_mps, "vy_mps": v.vy_mps, "yaw_rate_rad_s": v.yaw_rate_rad_s}
