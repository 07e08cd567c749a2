"""Terminal keyboard teleop over Zenoh, with a live status line.

Keys change the commanded velocity in steps; the velocity is re-sent at
``SEND_RATE_HZ`` (that is the deadman's heartbeat: if this process dies, the
backend stops the robot within its deadman time).

    w / s   faster forward / backward      a / d   sideways left / right
    q / e   turn left / right              space   stop (zero velocity)
    1 2 3 4 tripod, quadruped, one-by-one, stairs    x  e-stop   r  reset (clears an e-stop)
    p       push 300 N to the left, 0.3 s  l       release / take the control lease
    Ctrl-C  quit (stops the robot and releases the lease)

With ``--user`` the teleop asks the listener for its role first: a viewer is
told that it can watch and not command, and sends nothing.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import termios
import time
import tty
from dataclasses import dataclass
from typing import Any, TextIO

from backend.wire.client import RobotClient
from backend.wire.link import LinkOptions
from backend.wire.protocol import ProtocolError

SEND_RATE_HZ = 10.0
VX_STEP_MPS, VY_STEP_MPS, YAW_STEP_RAD_S = 0.02, 0.02, 0.05
VX_MAX_MPS, VY_MAX_MPS, YAW_MAX_RAD_S = 0.2, 0.12, 0.3
GAIT_KEYS = {"1": "tripod", "2": "quadruped", "3": "one-by-one", "4": "stairs"}
QUIT_KEYS = {"\x03", "\x04"}  # Ctrl-C, Ctrl-D


@dataclass
class DriveTarget:
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    yaw_rate_rad_s: float = 0.0

    def nudge(self, key: str) -> bool:
        """Apply a drive key; False when the key is not a drive key."""
        steps = {
            "w": ("vx_mps", VX_STEP_MPS, VX_MAX_MPS),
            "s": ("vx_mps", -VX_STEP_MPS, VX_MAX_MPS),
            "a": ("vy_mps", VY_STEP_MPS, VY_MAX_MPS),
            "d": ("vy_mps", -VY_STEP_MPS, VY_MAX_MPS),
            "q": ("yaw_rate_rad_s", YAW_STEP_RAD_S, YAW_MAX_RAD_S),
            "e": ("yaw_rate_rad_s", -YAW_STEP_RAD_S, YAW_MAX_RAD_S),
        }
        if key == " ":
            self.vx_mps = self.vy_mps = self.yaw_rate_rad_s = 0.0
            return True
        if key not in steps:
            return False
        name, step, limit = steps[key]
        setattr(self, name, round(max(-limit, min(limit, getattr(self, name) + step)), 4))
        return True


def status_line(client: RobotClient, target: DriveTarget, note: str) -> str:
    """One line: link, time, real-time factor, gait, pose, margin, lease, command, last note."""
    state = client.state
    link = "online" if client.online else "OFFLINE"
    if state is None or client.state_age_s > 2.0:
        body = "no state"
    else:
        x, y, _ = state["body"]["pos_m"]
        rtf = state.get("rtf")
        stab = state["stability"]
        holder = state.get("lease_holder")
        lease = "you" if holder == client.operator else (holder or "free")
        body = (
            f"t {state['t_s']:7.1f} s  rtf {rtf if rtf is None else round(rtf, 2)}  {state['gait']:10s} "
            f"x {x:6.2f} y {y:6.2f} m  margin {stab['margin']:.2f}/{stab['margin_predicted']:.2f}  "
            f"control {lease}{'  E-STOP' if state['estop'] else ''}"
        )
    drive = f"cmd {target.vx_mps:+.2f} {target.vy_mps:+.2f} m/s {target.yaw_rate_rad_s:+.2f} rad/s"
    return f"[{link}] {body} | {drive} | {note}"


def _read_keys(fd: int, timeout_s: float) -> str:
    """Keys typed within the timeout; end of input (stdin closed) reads as Ctrl-D."""
    ready, _, _ = select.select([fd], [], [], timeout_s)
    if not ready:
        return ""
    return os.read(fd, 64).decode(errors="ignore") or "\x04"


def _latest_event_note(client: RobotClient, seen: int) -> tuple[str | None, int]:
    events = client.events()
    mine = [e for e in events[seen:] if e.get("operator") in (None, client.operator)]
    return (f"{mine[-1]['kind']}: {mine[-1]['message']}" if mine else None), len(events)


def access_note(access: dict[str, Any] | None) -> str | None:
    """Why this user cannot command (from :meth:`RobotClient.access`), or None when it may."""
    if access is None or access.get("may_command", True):
        return None
    role = access.get("role") or "not in the users file"
    return f"you are {access.get('user')} ({role}): view only, the access control drops your commands"


def run_teleop(link: LinkOptions, robot_id: str, *, stdin: TextIO = sys.stdin, out: TextIO = sys.stdout) -> int:
    """Drive the robot from the keyboard until Ctrl-C / Ctrl-D; returns the exit code."""
    fd = stdin.fileno()
    print(__doc__.split("\n\n", 1)[1].rstrip(), file=out, flush=True)
    with _cbreak(fd), RobotClient(link, robot_id, operator=f"teleop-{os.getpid()}") as client:
        target, note, seen = DriveTarget(), "keys: w a s d q e, space stops", 0
        view_only = access_note(client.access()) if link.user is not None else None
        note = view_only or note
        period = 1.0 / SEND_RATE_HZ
        next_send = time.monotonic()
        with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C raises SIGINT in cbreak mode
            while True:
                keys = _read_keys(fd, max(0.0, next_send - time.monotonic()))
                if any(k in QUIT_KEYS for k in keys):
                    break
                for key in keys:
                    note = view_only or _handle_key(client, target, key) or note
                if time.monotonic() >= next_send:
                    next_send = max(next_send + period, time.monotonic() - period)
                    if client.online and view_only is None:
                        client.drive(target.vx_mps, target.vy_mps, target.yaw_rate_rad_s)
                    event_note, seen = _latest_event_note(client, seen)
                    note = event_note or note
                    print(f"\r\033[K{status_line(client, target, note)}"[:400], end="", file=out, flush=True)
        with contextlib.suppress(ProtocolError):
            if view_only is None:
                client.drive(0.0, 0.0, 0.0)
            if (client.state or {}).get("lease_holder") == client.operator:
                client.send("lease", action="release")
    print("\nteleop: stopped", file=out, flush=True)
    return 0


def _handle_key(client: RobotClient, target: DriveTarget, key: str) -> str | None:
    if target.nudge(key):
        return None
    commands: dict[str, tuple[str, dict[str, Any]]] = {
        "x": ("estop", {}),
        "r": ("reset", {}),
        "p": ("push", {"force_n": [0.0, 300.0, 0.0], "duration_s": 0.3}),
        **{k: ("gait", {"gait": g}) for k, g in GAIT_KEYS.items()},
    }
    if key == "l":
        state = client.state or {}
        action = "release" if state.get("lease_holder") == client.operator else "acquire"
        client.send("lease", action=action)
        return f"lease {action} sent"
    if key not in commands:
        return None
    name, fields = commands[key]
    if name in ("estop", "reset"):
        target.nudge(" ")
    client.send(name, **fields)
    return f"{name} sent"


@contextlib.contextmanager
def _cbreak(fd: int):
    """Keys without Enter and without echo, restored on exit; a no-op when stdin is not a terminal."""
    if not os.isatty(fd):
        yield
        return
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
