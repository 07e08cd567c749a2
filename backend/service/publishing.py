"""Publishing the backend's state and events (docs/protocol.md "State", "Events").

The loop hands each tick's results (copies) to :class:`StatePublisher`, whose
thread keeps only the newest, encodes the ``state`` message at the state rate
and puts it with congestion control *drop* (a late state is worthless),
puts every event at once with *block* (none may be lost), and a refusal's
full reason to its sender alone (``reply/<sender>``). The loop never waits
on the network; it puts one state itself, the one that shows an e-stop
(drop, so it cannot block either).
"""

from __future__ import annotations

import base64
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from backend.control.controller import Telemetry
from backend.frames import SensorFrame
from backend.recording.channels import Topic
from backend.recording.tap import NO_RECORDING, Tap
from backend.wire import messages, protocol
from backend.wire.protocol import Keys
from robot_model.rotations import Array


@dataclass(frozen=True)
class Outgoing:
    """What the loop hands the publisher for one tick (copies: the publisher never sees live objects)."""

    telemetry: Telemetry
    frame: SensorFrame
    links: Array
    planned_feet_w_m: Array  # (6, 3) in the controller's odometry frame
    cog_w_m: Array  # (3,) whole-robot centre of mass
    status: dict[str, Any]


def event_message(t_s: float, kind: str, message: str, **extra: Any) -> dict:
    return {
        "v": protocol.PROTOCOL_VERSION,
        "t_s": round(t_s, 4),
        "wall_s": time.time(),
        "kind": kind,
        "message": message,
        **{k: v for k, v in extra.items() if v is not None},
    }


class StatePublisher:
    """Publisher thread: encodes the newest tick's state at the state rate, and every event at once."""

    def __init__(self, session: zenoh.Session, keys: Keys, rate_hz: float, *, recording: Tap = NO_RECORDING) -> None:
        self._period_s = 1.0 / rate_hz
        self._recording = recording  # everything put is handed to it too (backend.recording)
        self._state = session.declare_publisher(keys.state, congestion_control=zenoh.CongestionControl.DROP)
        self._events = session.declare_publisher(keys.events, congestion_control=zenoh.CongestionControl.BLOCK)
        self._robot_id = keys.robot_id
        self._lidar = session.declare_publisher(keys.lidar, congestion_control=zenoh.CongestionControl.DROP)
        self._lidar_points: list[Array] = []
        self._lidar_progress = 0.0
        self._lidar_t_s = 0.0
        self._latest: Outgoing | None = None
        self._pending_events: list[dict] = []
        self._pending_replies: list[tuple[str, dict]] = []
        self._session = session
        self._urgent = False
        self._wake = threading.Condition()
        self._closed = False
        self.published = 0
        self._seq = 0
        self._rephase = False  # a state went out inline: the next is due a period later
        self._thread = threading.Thread(target=self._run, name="state-publisher", daemon=True)
        self._thread.start()

    def submit(self, events: list[dict], outgoing: Outgoing, *, urgent: bool = False, inline: bool = False) -> None:
        """The tick's events (sent at once) and state (at the state rate; ``urgent``: at once, e.g. the answer
        to a command). ``inline``: encoded and put by the caller itself, now (~0.1-0.2 ms: for an e-stop, or an
        answer, whose state must not wait for another thread to be scheduled and win the GIL)."""
        if inline:  # the state only: events are put with congestion control *block*, never by the loop
            with self._wake:
                self._latest, self._seq, self._rephase = None, self._seq + 1, True
                seq = self._seq
                self._pending_events.extend(events)
                self._wake.notify()
            data = protocol.encode(state_message(self._robot_id, seq, outgoing))
            self._state.put(data)
            self._recording.put(Topic.STATE, data)
            self.published += 1
            return
        with self._wake:
            self._latest = outgoing
            self._urgent = self._urgent or urgent
            if events or urgent:
                self._pending_events.extend(events)
                self._wake.notify()

    def reply(self, key: str, body: dict) -> None:
        """A message for one sender alone (its ``reply/<sender>`` key), sent at once (any thread may call it)."""
        with self._wake:
            self._pending_replies.append((key, body))
            self._wake.notify()

    def submit_lidar(self, t_s: float, points_w: Array, progress: float) -> None:
        """Points of one scan (a copy); they go out with the next lidar message."""
        with self._wake:
            self._lidar_points.append(points_w)
            self._lidar_progress, self._lidar_t_s = progress, t_s

    def close(self) -> None:
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._thread.join(timeout=2.0)
        self._state.undeclare()
        self._events.undeclare()
        self._lidar.undeclare()

    def _run(self) -> None:
        next_due = time.monotonic()
        while True:
            with self._wake:
                self._wake.wait(timeout=max(0.0, next_due - time.monotonic()))
                if self._closed:
                    return
                events, self._pending_events = self._pending_events, []
                replies, self._pending_replies = self._pending_replies, []
                lidar, self._lidar_points = self._lidar_points, []
                lidar_progress, lidar_t_s = self._lidar_progress, self._lidar_t_s
                now = time.monotonic()
                if self._urgent:
                    next_due, self._urgent = now, False
                elif self._rephase:
                    next_due = max(next_due, now + self._period_s)
                self._rephase = False
                latest = self._latest if now >= next_due else None
                if latest is not None:
                    self._latest, self._seq = None, self._seq + 1
                    seq = self._seq
                elif now >= next_due:  # due and nothing new (the loop paused): sleep a period, not spin
                    next_due = now + self._period_s
            for event in events:
                data = protocol.encode(event)
                self._events.put(data)
                self._recording.put(Topic.EVENTS, data)
            for key, body in replies:
                self._session.put(key, protocol.encode(body), congestion_control=zenoh.CongestionControl.BLOCK)
                self._recording.reply(key, body)
            if lidar:
                data = protocol.encode(lidar_message(lidar_t_s, np.concatenate(lidar), lidar_progress))
                self._lidar.put(data)
                self._recording.put(Topic.LIDAR, data)
            if latest is not None:
                data = protocol.encode(state_message(self._robot_id, seq, latest))
                self._state.put(data)
                self._recording.put(Topic.STATE, data)
                self.published += 1
                next_due = max(next_due + self._period_s, time.monotonic() - self._period_s)


def _r(values: Array | None, digits: int = 4) -> list | None:
    return None if values is None else np.round(np.asarray(values, dtype=float), digits).tolist()


def state_message(robot_id: str, seq: int, out: Outgoing) -> messages.State:
    """The ``state`` message (:class:`backend.wire.messages.State`; docs/protocol.md lists every field)."""
    tel, frame, est = out.telemetry, out.frame, out.telemetry.stability
    forces, planned = _r(frame.foot_force_w_n, 1), _r(out.planned_feet_w_m)
    filtered = np.round(np.asarray(est.force_filtered_n, dtype=float), 1).tolist()
    contact, phases = tel.contact, tel.leg_phase
    status = out.status  # the loop's own fields, each a field of State
    return messages.State(
        robot_id=robot_id,
        seq=seq,
        t_s=round(frame.time_s, 4),
        wall_s=time.time(),
        body=messages.BodyState(
            pos_m=_r(frame.body_pos_w_m),
            quat_wxyz=_r(frame.body_quat_wxyz, 5),
            rpy_rad=_r(tel.body_rpy_rad, 5),
            vel_mps=_r(frame.body_vel_w_mps),
            angvel_rad_s=_r(frame.body_angvel_w_rad_s),
        ),
        actuators=messages.ActuatorState(
            length_m=_r(frame.actuator_pos_m, 5), setpoint_m=_r(tel.q_ref_m, 5), saturated=tel.servo_saturated
        ),
        legs=[
            messages.LegState(
                leg=i + 1,
                phase=phases[i].value,
                contact=bool(contact[i]),
                force_n=forces[i],
                force_filtered_z_n=filtered[i],
                foot_planned_m=planned[i],
            )
            for i in range(6)
        ],
        stability=messages.StabilityState(
            margin=round(est.margin, 4),
            margin_predicted=round(est.margin_predicted, 4),
            zmp_m=_r(est.zmp_w_m),
            zmp_predicted_m=_r(est.zmp_predicted_w_m),
            zmp_multibody_m=_r(tel.zmp_multibody_w_m),
            support_polygon_m=_r(est.support_polygon_w_m),
            total_force_n=round(est.total_force_n, 1),
            cog_m=_r(out.cog_w_m),
        ),
        gait=tel.gait.value,
        operator_gait="auto" if tel.auto_gait else tel.operator_gait.value,
        adapting=tel.adapting,
        estop=tel.estopped,
        command=messages.Velocity(
            vx_mps=tel.command.vx_mps, vy_mps=tel.command.vy_mps, yaw_rate_rad_s=tel.command.yaw_rate_rad_s
        ),
        speed_mps=round(float(np.hypot(*frame.body_vel_w_mps[:2])), 4),
        step_index=tel.step_index,
        links=_r(out.links, 4),
        lidar=messages.LidarStatus(**status["lidar"]),
        recording=None if status.get("recording") is None else messages.RecordingStatus(**status["recording"]),
        velocity_request=messages.Velocity(**status["velocity_request"]),
        # a new field: add it to State
        **{k: v for k, v in status.items() if k not in ("lidar", "recording", "velocity_request")},
    )


def lidar_message(t_s: float, points_w: Array, progress: float) -> dict:
    """The ``lidar`` message: world-frame points (k, 3) as little-endian float32, base64."""
    points = np.asarray(points_w, dtype="<f4").reshape(-1, 3)
    return {
        "v": protocol.PROTOCOL_VERSION,
        "t_s": round(t_s, 4),
        "count": len(points),
        "sweep_progress": round(progress, 3),
        "dtype": "<f4",
        "points_b64": base64.b64encode(points.tobytes()).decode(),
    }
