"""Plan-ahead: the servo tick evaluates ready steps; planning happens beforehand, elsewhere.

The paper's rolling planner plans the next step while the current one runs.
:class:`PlanAhead` is the tick's side of that: it holds a replica of the gait
planner (``view``) whose current step it evaluates, forwards every change to
the planner replica of a runner (backend.control.plan_worker: in-process in
simulated time, or a worker process), and takes finished plans back:

* at a step boundary it adopts the boundary plan if one is ready and still
  holds (planned on the same basis, with the contacts the boundary now
  shows); it never plans and never waits;
* a plan not ready at the boundary: the body coasts on at its planned
  velocity for up to ``grace_s`` (the next step starts with that state, so
  a plan arriving in time joins smoothly); after that the step ends with a
  hold of the stance (``GaitPlanner.hold_at_boundary``: no foot moves, the
  body comes to rest) and a ``plan`` event, and the planner plans on from
  the hold. Each hold in a row lasts twice the one before (``HOLD_STEP_S``
  up to ``LONGEST_HOLD_S``; not while the planner process is still
  importing), so a planner slower than a hold (a starved process) still
  catches up: its plan for the hold's end comes in time;
* a touch-down re-plan (``touch_down``) is asked for the instant
  ``interrupt_lead_s`` ahead and adopted from then on when ready; one that
  comes later than ``grace_s`` after its instant, or that was planned before a
  later change (a foot landed meanwhile), is asked again from a later instant
  (with an event) while its step lasts. A halt (the operator's stop) asked
  again starts each time ``RETRY_LEAD_S`` further ahead, doubling up to
  ``LONGEST_RETRY_LEAD_S``, so a planner slower than the lead is still in time,
  and a halt whose step ends before its plan comes is asked again on the next
  step. (Other touch-downs keep the same lead: an adaptation's or compliance's
  re-plan that misses its step is planned anew with the next.)

Per tick the cost is a non-blocking poll of the runner, a few hundred bytes
of messages, and at most one unpickling of a planned replica (~4 KB, ~0.1 ms,
once per step). Same contract as ``GaitPlanner`` for the calls the
controller makes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from backend.control import touchdown
from backend.control.carry import CarryPlanner
from backend.control.feasibility import yaw_rotation
from backend.control.gaits import Gait, GaitParams
from backend.control.mapped_ground import MappedGround
from backend.control.plan_worker import (
    CHANGES_BASIS,
    Adopt,
    Call,
    Contact,
    Held,
    Init,
    Interrupt,
    Message,
    PlanResult,
    ResultKind,
    Runner,
    Share,
)
from backend.control.planner import BodyVelocity, GaitPlanner, PlannedState, PlannerConfig, PlannerEvent
from backend.control.stairs import StairProfile, StairsConfig
from backend.control.step import HOLD_STEP_S
from backend.control.trajectory import Trajectory
from backend.params import tunable, validate
from robot_model.rotations import Array

LONGEST_HOLD_S = 3.2  # the longest hold of the stance waiting for a plan (the fifth late boundary in a row)
RETRY_LEAD_S = 0.02  # a halt's re-plan asked again starts this much further ahead, doubling each time
LONGEST_RETRY_LEAD_S = 0.32  # ... up to this (a planner that slow still gets its halt in within the step)


@dataclass(frozen=True, kw_only=True)
class PlanAheadConfig:
    """How long the tick waits, in planned motion, for a plan that is not ready."""

    grace_s: float = tunable(0.01, 0.0, 0.05, 0.002, "s")  # the body coasts this long at a late boundary
    interrupt_lead_s: float = tunable(0.0, 0.0, 0.02, 0.002, "s")  # a touch-down re-plan starts this far ahead

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class _Pending:
    request_id: int
    start_s: float
    step_index: int
    step_out: bool
    ask: Interrupt  # as sent: asked again, from a later instant, when its plan comes too late
    attempt: int = 0  # how many times it was asked before
    halt: bool = False  # the operator's stop (not an adaptation): carried to the next step if its step ends first


def coast(state: PlannedState, dt_s: float) -> PlannedState:
    """``state`` carried on ``dt_s`` at its body's planned velocity and yaw rate, the feet where they are."""
    wz = float(state.body_angvel_w_rad_s[2])
    turn = yaw_rotation(wz * dt_s)
    return replace(
        state,
        time_s=state.time_s + dt_s,
        body_pos_w_m=state.body_pos_w_m + state.body_vel_w_mps * dt_s,
        body_yaw_rad=state.body_yaw_rad + wz * dt_s,
        body_rot_w=turn @ state.body_rot_w,
        feet_vel_w_mps=np.zeros_like(state.feet_vel_w_mps),
    )


class PlanAhead:
    """The tick's side of the rolling planner (see module docstring): ``update(t, contact)`` once per tick."""

    def __init__(self, planner: GaitPlanner, runner: Runner, config: PlanAheadConfig | None = None) -> None:
        self.view = planner
        self.ahead = config or PlanAheadConfig()
        self._runner = runner
        self._shared = runner.shared
        self._seq = self._basis = 0
        self._events: list[PlannerEvent] = []
        self._last: dict[str, tuple[Any, ...]] = {}
        self._contact: tuple[bool, ...] | str | None = "unset"
        self._boundary: PlanResult | None = None
        self._interrupts: dict[int, PlanResult] = {}
        self._pending: _Pending | None = None
        self._carried: _Pending | None = None  # a halt whose step ended before its plan came: for the next step
        self._next_request = 0
        self._waiting_contact: tuple[bool, ...] | str | None = "unset"  # frozen at a boundary without a plan
        self._late_reported = False  # a late boundary was reported; cleared by the next adoption
        self._holds = 0  # holds in a row since the last adoption
        self._send(Share("geom", planner.geom))
        self._shared.register("geom", planner.geom)
        self._send(Init(self._shared.dumps(planner)))

    # --- messages ------------------------------------------------------------------------
    def _send(self, message: Message) -> None:
        self._seq += 1
        if isinstance(message, CHANGES_BASIS):
            self._basis = self._seq
        self._runner.send(message)

    def _call(self, method: str, *args: Any, dedupe: bool = False) -> Any:
        """``method`` on the tick's replica now and on the planner's in order; with ``dedupe`` a repeat of
        the last arguments is not sent (the controller asks for its request every tick)."""
        if dedupe:
            if method in self._last and _same(self._last[method], args):
                return None
            self._last[method] = args
        result = getattr(self.view, method)(*args)
        self._send(Call(method, args))
        return result

    def request(self, command: BodyVelocity, gait: Gait | None = None, params: GaitParams | None = None) -> None:
        self._call("request", command, gait, params, dedupe=True)

    def hold_swings(self, hold: bool) -> None:
        self._call("hold_swings", hold, dedupe=True)

    def sense_touch_down(self, landing_depth_m: float | None) -> None:
        self._call("sense_touch_down", landing_depth_m)

    def move_supports(self, dz_w_m: Array) -> None:
        self._call("move_supports", np.asarray(dz_w_m, dtype=float).copy())

    def set_stairs(self, profile: StairProfile | None, config: StairsConfig | None = None) -> None:
        self._call("set_stairs", profile, config)

    def set_ground_map(self, ground: MappedGround | None) -> None:
        if ground is not None:  # the map's grid goes over once, by value; from then on by reference (one
            # key: the previous map is let go; a plan made on it is stale anyway, planned on an older basis)
            self._send(Share("map", ground.elevation))
            self._shared.register("map", ground.elevation)
        self._call("set_ground_map", ground)

    def shift_ground_map(self, shift_xy_m: Array) -> None:
        self._call("shift_ground_map", np.asarray(shift_xy_m, dtype=float)[:2].copy())

    def reset(self, time_s: float, body_pos_w_m: Array, body_yaw_rad: float, feet_w_m: Array) -> None:
        self._boundary, self._pending, self._carried, self._waiting_contact = None, None, None, "unset"
        self._interrupts.clear()
        self._holds = 0
        self._call("reset", time_s, np.asarray(body_pos_w_m, dtype=float).copy(), body_yaw_rad, np.array(feet_w_m))

    def land(self, time_s: float, leg: int, foot_w_m: Array) -> bool:
        """A swing foot touched down (``GaitPlanner.land``): on both replicas; False if it was not swinging."""
        foot = np.array(foot_w_m, dtype=float)
        if not self.view.land(time_s, leg, foot):
            return False
        self._send(Call("land", (time_s, leg, foot)))
        return True

    def touch_down(
        self,
        time_s: float,
        reason: str,
        body_height_m: float | None = None,
        step_out_w_m: Array | None = None,
        *,
        halt: bool = False,
    ) -> bool:
        """Ask for ``GaitPlanner.touch_down`` from ``interrupt_lead_s`` ahead; False when there is nothing to
        put down (the same test the planner makes) or the same is asked already. ``halt``: the walk is
        stopping (the body comes to rest), so a re-plan that misses its step is asked again on the next."""
        step = self.view._step
        if step is None or not touchdown.wants_touch_down(step, time_s, step_out_w_m is not None, halt):
            return False
        pending = self._pending
        if pending is not None and pending.step_index == step.index and (pending.step_out or step_out_w_m is None):
            return False
        out = None if step_out_w_m is None else np.asarray(step_out_w_m, dtype=float).copy()
        self._ask_interrupt(time_s, step.index, Interrupt(0, 0.0, reason, body_height_m, out, halt), halt=halt)
        return True

    def _ask_interrupt(
        self, time_s: float, step_index: int, ask: Interrupt, attempt: int = 0, *, halt: bool = False
    ) -> None:
        """Send ``ask`` for the instant ``interrupt_lead_s`` ahead; a halt asked again (``attempt`` > 0), further
        ahead: RETRY_LEAD_S more, doubling with each attempt up to LONGEST_RETRY_LEAD_S, so that a planner slower
        than the lead (a loaded machine) is still in time for one of them."""
        self._next_request += 1
        lead = self.ahead.interrupt_lead_s
        if attempt and halt:
            lead += min(RETRY_LEAD_S * 2.0 ** (attempt - 1), LONGEST_RETRY_LEAD_S)
        ask = replace(ask, request_id=self._next_request, start_s=time_s + lead)
        self._pending = _Pending(
            ask.request_id, ask.start_s, step_index, ask.step_out_w_m is not None, ask, attempt, halt
        )
        self._send(ask)

    # --- the tick ------------------------------------------------------------------------
    def update(self, time_s: float, contact: tuple[bool, ...] | None = None) -> PlannedState:
        """The plan at ``time_s``: the current step evaluated, after adopting what is due and ready."""
        step = self.view._step
        if step is None:
            raise RuntimeError("PlanAhead.update before reset")
        if self._waiting_contact == "unset" and contact != self._contact:
            self._contact = contact
            self._send(Contact(contact))
        for result in self._runner.poll():
            if result.kind is ResultKind.BOUNDARY:
                self._boundary = result
            else:
                self._interrupts[result.request_id] = result
        self._take_interrupt(time_s)
        while time_s >= self.view._step.t_end_s - 1e-9:
            step = self.view._step
            if self._waiting_contact == "unset":
                self._waiting_contact = contact
            if self._boundary_ready(step.index):
                assert self._boundary is not None
                self._adopt(self._boundary)
                continue
            late_s = time_s - step.t_end_s
            if late_s < self.ahead.grace_s - 1e-9:
                return coast(self.view._evaluate(step, step.t_end_s), late_s)
            if not self._late_reported:  # once until a plan is adopted again
                self._late_reported = True
                why = "the planner stopped" if self._runner.failed else "not planned yet"
                message = f"step {step.index + 1} {why} {late_s * 1e3:.0f} ms after its start: holding the stance"
                self._events.append(PlannerEvent(time_s, "plan", message))
            held = self._waiting_contact
            assert not isinstance(held, str)
            hold_s = min(HOLD_STEP_S * 2.0**self._holds, LONGEST_HOLD_S)
            if self._runner.ready:  # (a planner still importing is not slow: its first plan comes at once)
                self._holds += 1
            self.view.hold_at_boundary(held, hold_s)
            self._send(Held(held, hold_s))
            self._waiting_contact, self._boundary, self._carried = "unset", None, None  # a hold comes to rest
        self._ask_carried(time_s)
        return self.view._evaluate(self.view._step, time_s)

    def _boundary_ready(self, step_index: int) -> bool:
        result, contact = self._boundary, self._waiting_contact
        if result is None or result.basis != self._basis or result.step_index != step_index:
            return False
        assert not isinstance(contact, str)
        return all(
            a is None or (contact is not None and a == contact[leg]) for leg, a in enumerate(result.assumed_contact)
        )

    def _take_interrupt(self, time_s: float) -> None:
        pending = self._pending
        if pending is None or time_s < pending.start_s - 1e-9:
            return
        result = self._interrupts.pop(pending.request_id, None)
        late_s = time_s - pending.start_s
        if result is None:
            if late_s > self.ahead.grace_s + 1e-9:  # too late to join smoothly: asked again from a later instant
                self._pending = None
                step = self.view._step
                if step is not None and step.index == pending.step_index and step.swings and not step.held:
                    self._events.append(PlannerEvent(time_s, "plan", "touch-down re-plan late: asked again"))
                    self._ask_interrupt(time_s, step.index, pending.ask, pending.attempt + 1, halt=pending.halt)
                elif step is not None and step.index != pending.step_index:
                    self._carry(pending)
            return
        self._pending = None
        step = self.view._step
        assert step is not None
        if not result.accepted:
            return
        if result.step_index != step.index:  # the step it interrupted is over: the next was planned after it
            return
        if result.basis != self._basis:  # planned before a later change (a foot landed): asked again on it
            if step.swings and not step.held:
                self._events.append(PlannerEvent(time_s, "plan", "touch-down re-plan overtaken: asked again"))
                self._ask_interrupt(time_s, step.index, pending.ask, pending.attempt + 1, halt=pending.halt)
            return
        self._adopt(result)

    def _adopt(self, result: PlanResult) -> None:
        self._events += self.view.drain_events()
        self.view = self._shared.loads(result.planner)
        self._events += result.events
        self._send(Adopt(result.result_id))
        self._late_reported, self._holds = False, 0
        self._boundary, self._waiting_contact = None, "unset"
        self._interrupts.clear()
        if result.kind is ResultKind.BOUNDARY:
            if self._pending is not None:
                self._carry(self._pending)
            self._pending = None

    def _carry(self, pending: _Pending) -> None:
        """A halt whose step ended before its plan came is asked again on the next step (``_ask_carried``), so
        that the robot still stops instead of walking that step at speed. (An adaptation's touch-down is not:
        the next step is planned on the margin anew.)"""
        if pending.halt:
            self._carried = pending

    def _ask_carried(self, time_s: float) -> None:
        carried, self._carried = self._carried, None
        step = self.view._step
        if carried is None or self._pending is not None or step is None or not step.swings or step.held:
            return
        self._events.append(PlannerEvent(time_s, "plan", "touch-down re-plan carried to the next step"))
        self._ask_interrupt(time_s, step.index, carried.ask, carried.attempt + 1, halt=True)

    def drain_events(self) -> list[PlannerEvent]:
        events = self._events + self.view.drain_events()
        self._events = []
        return events

    def close(self) -> None:
        """Stop the runner (a worker process exits)."""
        self._runner.close()

    # --- read-only, from the tick's replica ------------------------------------------------
    @property
    def carry(self) -> CarryPlanner:
        return self.view.carry

    @property
    def config(self) -> PlannerConfig:
        return self.view.config

    @property
    def footholds_w_m(self) -> Array:
        return self.view.footholds_w_m

    @property
    def on_stairs(self) -> bool:
        return self.view.on_stairs

    @property
    def body_pitch_rad(self) -> float:
        return self.view.body_pitch_rad

    @property
    def blind(self) -> bool:
        return self.view.blind

    @property
    def gait(self) -> Gait:
        return self.view.gait

    def swing_plan(self, leg: int) -> tuple[float, Trajectory] | None:
        return self.view.swing_plan(leg)


def _same(a: tuple[Any, ...], b: tuple[Any, ...]) -> bool:
    if len(a) != len(b):
        return False
    if all(x is y for x, y in zip(a, b, strict=True)):  # the controller's own objects, asked again every tick
        return True
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and np.array_equal(x, y)):
                return False
        elif x != y:
            return False
    return True
