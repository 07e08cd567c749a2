"""The paper's push-recovery experiment (section 5.2) replayed live against a backend, as commands.

Pure logic over state messages (docs/protocol.md "State"): :meth:`PushSequence.update`
takes the newest state and returns the commands to send now. With ``walk_mps``
set it is the whole scenario (reset, tripod, walk, three pushes, halt); without,
it only fires the three pushes while the operator drives (the push panel's preset).
Like ``hexapod scenario push-recovery``, each push goes to the left of the robot at
the top of the body for 0.3 s, fired at the first instant tripod 1-3-5 supports
(legs 2, 4, 6 swinging) after its time; pushes are 9 s apart as in the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from console.geometry import yaw_of
from console.operator import Command

PAPER_FORCES_N = (250.0, 400.0, 750.0)
PUSH_DURATION_S = 0.3
PUSH_POINT_BODY_M = (0.0, 0.0, 0.09)  # top of the body box
PUSH_INTERVAL_S = 9.0  # 18, 27, 36 s in the paper
WALK_MPS = 0.12
SETTLE_S = 1.0  # after the reset, before walking
FIRST_PUSH_AFTER_S = 6.0  # of walking: the tripod is in its stride by then
WATCH_S = 2.0  # margin minimum taken over this long after each push
MAX_WAIT_FOR_PHASE_S = 3.0  # fire anyway if tripod 1-3-5 never supports alone


def tripod_135_supports(state: dict[str, Any]) -> bool:
    """Legs 1, 3, 5 stand and 2, 4, 6 swing (planned phases)."""
    phases = [leg["phase"] for leg in state["legs"]]
    return all(phases[i] == "stance" for i in (0, 2, 4)) and all(phases[i] == "swing" for i in (1, 3, 5))


def push_left_of(state: dict[str, Any], force_n: float) -> list[float]:
    """World-frame force of magnitude force_n toward the robot's left (body +y)."""
    yaw = yaw_of(state["body"]["quat_wxyz"])
    return [round(-force_n * math.sin(yaw), 3), round(force_n * math.cos(yaw), 3), 0.0]


@dataclass
class PushResult:
    force_n: float
    t_s: float
    min_margin: float = 1.0
    min_margin_predicted: float = 1.0


@dataclass
class PushSequence:
    """``walk_mps=None``: pushes only. ``update(state)`` once per loop tick; ``done`` when finished."""

    walk_mps: float | None = WALK_MPS
    forces_n: tuple[float, ...] = PAPER_FORCES_N
    results: list[PushResult] = field(default_factory=list)
    done: bool = False
    _t0_s: float | None = None  # simulated time of the start
    _stage: str = "start"

    @property
    def push_times_s(self) -> list[float]:
        """Simulated times [s, since the start] at which each push becomes due."""
        lead = (SETTLE_S + FIRST_PUSH_AFTER_S) if self.walk_mps is not None else 0.5
        return [lead + k * PUSH_INTERVAL_S for k in range(len(self.forces_n))]

    @property
    def end_s(self) -> float:
        return self.push_times_s[-1] + MAX_WAIT_FOR_PHASE_S + WATCH_S + 1.0

    def progress(self, state: dict[str, Any] | None) -> str:
        if self._t0_s is None or state is None:
            return "not started"
        elapsed = state["t_s"] - self._t0_s
        fired = ", ".join(f"{r.force_n:.0f} N: margin min {r.min_margin:.2f}" for r in self.results)
        head = "done" if self.done else f"{elapsed:.1f} s of {self.end_s:.0f} s"
        return f"{head}; pushes {len(self.results)}/{len(self.forces_n)}" + (f" ({fired})" if fired else "")

    def update(self, state: dict[str, Any]) -> list[Command]:
        if self.done:
            return []
        t = state["t_s"]
        out: list[Command] = []
        if self._t0_s is None:
            self._t0_s = t
            if self.walk_mps is not None:
                out += [Command("reset", {}), Command("gait", {"gait": "tripod"})]
            return out
        elapsed = t - self._t0_s
        for result in self.results:
            if result.t_s <= t <= result.t_s + WATCH_S:
                s = state["stability"]
                result.min_margin = min(result.min_margin, s["margin"])
                result.min_margin_predicted = min(result.min_margin_predicted, s["margin_predicted"])
        walking = self.walk_mps is not None and SETTLE_S <= elapsed < self.end_s
        if walking:
            out.append(Command("velocity", {"vx_mps": self.walk_mps, "vy_mps": 0.0, "yaw_rate_rad_s": 0.0}))
        k = len(self.results)
        if k < len(self.forces_n):
            due = self.push_times_s[k]
            late = elapsed >= due + MAX_WAIT_FOR_PHASE_S
            if elapsed >= due and (tripod_135_supports(state) or late):
                force = self.forces_n[k]
                out.append(
                    Command(
                        "push",
                        {
                            "force_n": push_left_of(state, force),
                            "duration_s": PUSH_DURATION_S,
                            "point_body_m": list(PUSH_POINT_BODY_M),
                        },
                    )
                )
                self.results.append(PushResult(force, t))
        elif elapsed >= self.results[-1].t_s - self._t0_s + WATCH_S and (
            self.walk_mps is None or elapsed >= self.end_s
        ):
            self.done = True
            if self.walk_mps is not None:
                out.append(Command("velocity", {"vx_mps": 0.0, "vy_mps": 0.0, "yaw_rate_rad_s": 0.0}))
        return out
