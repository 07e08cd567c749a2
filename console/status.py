"""The status read-out every browser sees: link, clock, gait, commanded vs measured motion, margin, control.

Pure text from a state message (docs/protocol.md "State"); the console loop calls
:func:`status_markdown` at ``STATUS_HZ``.
"""

from __future__ import annotations

import math
from typing import Any

from console.alerts import link_problem

STOPPED_MPS = 0.02  # below this horizontal speed the body counts as at rest


def gait_label(state: dict[str, Any]) -> str:
    """The gait as the operator should read it: ``auto (tripod)`` while the rolling choice walks the tripod,
    ``quadruped (adapting; asked tripod)`` while the stability adaptation overrides the operator."""
    walked = state.get("gait", "?")
    asked = state.get("operator_gait", walked)
    if asked == "auto":
        return f"auto ({walked})"
    if state.get("adapting"):
        return f"{walked} (adapting; asked {asked})"
    return walked


def motion_line(state: dict[str, Any]) -> str:
    """Commanded velocity (what the backend holds) next to the measured one, body frame, and the heading;
    ``stopping`` while the command is zero and the body still moves."""
    request = state.get("velocity_request") or {}
    cvx, cvy = float(request.get("vx_mps", 0.0)), float(request.get("vy_mps", 0.0))
    cwz = float(request.get("yaw_rate_rad_s", 0.0))
    body = state.get("body") or {}
    yaw = float((body.get("rpy_rad") or (0.0, 0.0, 0.0))[2])
    vel = body.get("vel_mps") or (0.0, 0.0, 0.0)
    c, s = math.cos(yaw), math.sin(yaw)
    mvx, mvy = c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1]  # world -> body frame
    mwz = float((body.get("angvel_rad_s") or (0.0, 0.0, 0.0))[2])
    speed = float(state.get("speed_mps", math.hypot(mvx, mvy)))
    commanded_zero = (cvx, cvy, cwz) == (0.0, 0.0, 0.0)
    if commanded_zero and speed >= STOPPED_MPS:
        phase = " | **stopping**"
    elif commanded_zero:
        phase = " | at rest"
    else:
        phase = ""
    return (f"commanded vx {cvx:+.2f} vy {cvy:+.2f} m/s, turn {cwz:+.2f} rad/s | measured vx {mvx:+.2f} "
            f"vy {mvy:+.2f} m/s, turn {mwz:+.2f} rad/s ({speed:.2f} m/s){phase}  \n"
            f"heading **{math.degrees(yaw):.0f} deg**")  # fmt: skip


def _clock_line(state: dict[str, Any], rtf: float | None) -> str:
    """Simulated time and the real-time factor, with a warning while the backend runs slower than real time."""
    if rtf is None:
        return f"sim time {state['t_s']:.1f}"
    line = f"sim time **{state['t_s']:.1f} s** | RTF **{rtf:.2f}**"
    if state.get("slow"):
        line += f" | **SLOW: {state.get('late_ticks', 0.0) * 100:.0f} % of ticks late**"
    return line


def status_markdown(state: dict[str, Any] | None, online: bool, age_s: float,
                    min_margin_2s: float | None = None) -> str:  # fmt: skip
    """``min_margin_2s``: the lowest measured margin of the last 2 s of states (the plot's dips, which a 4 Hz
    read-out of the current margin misses)."""
    problem = link_problem(online, state, age_s)
    if state is None or not online:
        return f"**{problem}**"
    s = state["stability"]
    holder = state.get("lease_holder") or "nobody"
    link = "**backend: online**" if problem is None else f"**{problem}**"
    if state["estop"]:
        link += " | **E-STOP ENGAGED**"
    low = "" if min_margin_2s is None else f" | lowest of the last 2 s **{min_margin_2s:.2f}**"
    x, y, zb = state["body"]["pos_m"]
    lines = [
        link,
        _clock_line(state, state.get("rtf")),
        f"gait **{gait_label(state)}** | speed {state['speed_mps']:.2f} m/s",
        motion_line(state),
        f"margin **{s['margin']:.2f}** (predicted {s['margin_predicted']:.2f}){low}",
        f"body x {x:.2f} y {y:.2f} z {zb:.2f} m",
        f"control held by **{holder}**",
    ]
    recording = state.get("recording")
    if recording:
        lines.append(f"**REC** {recording['file']}, {recording['since_s']:.0f} s, {recording['bytes'] / 1e6:.1f} MB")
    return "  \n".join(lines)
