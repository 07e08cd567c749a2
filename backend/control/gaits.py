"""Gait library: gaits as data (phase tables) and their tunable parameters.

A phase table lists the steps of one gait cycle; each step names the legs
(0..5) that swing during it while the others support. A leg that swings in
one of n steps has duty factor (n - 1) / n: tripod "3+3" 1/2, quadruped "4+2"
2/3, one-by-one "5+1" 5/6 (paper section 4.1).

The carrying gaits (paper 4.1.2) hold one or two legs off the ground (``held``:
they carry the object and never walk); the other legs walk one at a time:
carrying with one leg is a "4+1" wave over five legs, carrying with two legs
(1 and 2, the front pair) a crawl on legs 3..6 in which the COG is moved into
the support triangle before each lift (``backend.control.carry``).

The climbing-stairs gait (paper 4.1.1) mixes them: per cycle two 4+2 steps,
then two 5+1 steps. The paper gives the reason, not the legs: "the projection
of the center of gravity is behind the line connecting foot 3 and 6 due to the
inclination of stairs". So the rear legs 4 and 5 must not swing together (the
four supports 1, 2, 3, 6 would leave the COG behind their rear edge, the line
3-6), while the front pair may: its four supports 3, 4, 5, 6 have the line 3-6
as their front edge, with the COG behind it. The cycle here: the middle pair
(3, 6), then the front pair (1, 2) as 4+2 steps (the middle feet have just
been placed ahead, so the COG is well behind the line 3-6 when 1 and 2 lift),
then the rear legs one by one (4, then 5) as 5+1 steps, each with five
supports whose rear edge runs from a middle foot to the other rear foot.
Every leg swings once per cycle of four steps (duty factor 3/4). Going down
the stairs the COG is ahead instead: the planner mirrors the table front to
rear (``backend.control.stairs.swing_legs_for``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from backend.params import tunable, validate
from robot_model.geometry import N_LEGS


class Gait(enum.Enum):
    TRIPOD = "tripod"
    QUADRUPED = "quadruped"
    ONE_BY_ONE = "one-by-one"
    CARRY_ONE = "carry-one"
    CARRY_TWO = "carry-two"
    STAIRS = "stairs"

    @classmethod
    def parse(cls, text: str) -> Gait:
        """Gait from its name ("tripod", "one-by-one", "carry-two", ...); ValueError naming the choices."""
        try:
            return cls(str(text).strip().lower())
        except ValueError:
            choices = ", ".join(g.value for g in cls)
            raise ValueError(f"unknown gait {text!r}: choose one of {choices}") from None


class LegPhase(enum.Enum):
    STANCE = "stance"
    SWING = "swing"
    HELD = "held"  # lifted, holding an object: neither supports nor walks


@dataclass(frozen=True)
class PhaseTable:
    """The steps of one gait cycle: ``steps[k]`` is the set of legs (0..5) swinging in step k.

    ``held`` legs hold an object (carrying gaits): they never swing; every other leg swings
    exactly once per cycle, and at least three walking legs support in every step.
    """

    label: str
    steps: tuple[frozenset[int], ...]
    held: frozenset[int] = frozenset()

    def __post_init__(self) -> None:
        if not self.held <= set(range(N_LEGS)):
            raise ValueError(f"{self.label}: held legs must be in 0..{N_LEGS - 1}, got {sorted(self.held)}")
        swings = [leg for step in self.steps for leg in step]
        if sorted(swings) != sorted(self.walking_legs):
            raise ValueError(f"{self.label}: every walking leg must swing exactly once per cycle (held legs never)")
        if any(len(self.walking_legs) - len(step) < 3 for step in self.steps):
            raise ValueError(f"{self.label}: every step needs at least three supporting legs")

    @property
    def walking_legs(self) -> frozenset[int]:
        """The legs that walk (all but the held ones)."""
        return frozenset(range(N_LEGS)) - self.held

    @property
    def n_steps(self) -> int:
        return len(self.steps)

    @property
    def duty_factor(self) -> float:
        """Fraction of the cycle each leg supports: (n - 1) / n."""
        return (self.n_steps - 1) / self.n_steps

    @property
    def supports(self) -> tuple[int, ...]:
        """Legs on the ground in each step: 4 for a 4+2 step, 5 for a 5+1 step."""
        return tuple(N_LEGS - len(step) for step in self.steps)

    @property
    def support_legs(self) -> tuple[frozenset[int], ...]:
        """The legs on the ground in each step: the walking legs that do not swing in it."""
        return tuple(self.walking_legs - step for step in self.steps)

    @property
    def stance_steps(self) -> int:
        """Steps a leg stays on the ground between two swings."""
        return self.n_steps - 1


def _table(label: str, *steps_1based: tuple[int, ...], held_1based: tuple[int, ...] = ()) -> PhaseTable:
    steps = tuple(frozenset(leg - 1 for leg in step) for step in steps_1based)
    return PhaseTable(label, steps, frozenset(leg - 1 for leg in held_1based))


# The wave of "5+1", rear to front on each side; a carrying gait walks it without its held legs.
WAVE_ORDER_1BASED = (4, 3, 2, 5, 6, 1)
# Legs 3..6 as a crawl: each lift leaves a triangle, and the COG moves only while all four are down
# (backend.control.carry). Right side rear to front, then left side front to rear (RR, MR, ML, RL):
# consecutive triangles share two legs, so the COG goes round a loop (left front, left rear, right rear,
# right front) instead of crossing diagonally, as the creep order 4, 3, 5, 6 would make it.
CRAWL_ORDER_1BASED = (4, 3, 6, 5)


def carry_one_table(held_leg: int) -> PhaseTable:
    """Carrying with one leg (index 0..5): a "4+1" wave over the other five."""
    if isinstance(held_leg, bool) or not isinstance(held_leg, int) or not 0 <= held_leg < N_LEGS:
        raise ValueError(f"held leg must be an index in 0..{N_LEGS - 1} (legs 1..{N_LEGS}), got {held_leg!r}")
    order = [(leg,) for leg in WAVE_ORDER_1BASED if leg != held_leg + 1]
    return _table("4+1", *order, held_1based=(held_leg + 1,))


# Legs named 1..6 clockwise from front-left: 1 FL, 2 FR, 3 MR, 4 RR, 5 RL, 6 ML.
PHASE_TABLES: dict[Gait, PhaseTable] = {
    Gait.TRIPOD: _table("3+3", (1, 3, 5), (2, 4, 6)),
    # diagonal pairs, so the four supports always form a wide quadrilateral
    Gait.QUADRUPED: _table("4+2", (1, 4), (3, 6), (2, 5)),
    # a wave, rear to front on each side
    Gait.ONE_BY_ONE: _table("5+1", *((leg,) for leg in WAVE_ORDER_1BASED)),
    Gait.CARRY_ONE: carry_one_table(0),
    Gait.CARRY_TWO: _table("2 held + crawl", *((leg,) for leg in CRAWL_ORDER_1BASED), held_1based=(1, 2)),
    # two 4+2 steps (middle pair, front pair), then two 5+1 steps (rear legs one by one): see above
    Gait.STAIRS: _table("4+2,4+2,5+1,5+1", (3, 6), (1, 2), (4,), (5,)),
}
CARRY_GAITS = frozenset({Gait.CARRY_ONE, Gait.CARRY_TWO})


@dataclass(frozen=True, kw_only=True)
class GaitParams:
    """Tunables of a gait. The stride is the foot's travel relative to the body during stance."""

    step_period_s: float = tunable(1.7, 0.8, 4.0, 0.1, "s")
    step_height_m: float = tunable(0.06, 0.02, 0.15, 0.01, "m")
    stride_limit_m: float = tunable(0.32, 0.05, 0.45, 0.01, "m")
    body_height_m: float = tunable(0.82, 0.70, 0.92, 0.01, "m")

    def __post_init__(self) -> None:
        validate(self)


def max_speed_mps(gait: Gait, params: GaitParams) -> float:
    """The fastest straight walk of ``gait``: the stride limit over a leg's stance time."""
    return params.stride_limit_m / (PHASE_TABLES[gait].stance_steps * params.step_period_s)


# One step is one swing: a 0.3 m stride needs ~1.7 s at 0.3 m/s screw speed (DESIGN.md 3).
DEFAULT_PARAMS: dict[Gait, GaitParams] = {
    Gait.TRIPOD: GaitParams(step_period_s=1.7),
    Gait.QUADRUPED: GaitParams(step_period_s=1.6),
    Gait.ONE_BY_ONE: GaitParams(step_period_s=1.4),
    # carrying: the body stands still while a foot swings, so a swing covers the whole stride
    Gait.CARRY_ONE: GaitParams(step_period_s=1.2, step_height_m=0.05, stride_limit_m=0.25),
    Gait.CARRY_TWO: GaitParams(step_period_s=1.2, step_height_m=0.05, stride_limit_m=0.20),
    # a 0.3 m stride over a 0.12 m rise: the swing lifts 0.17 m and travels 0.3 m (~2 s at 0.3 m/s screws)
    Gait.STAIRS: GaitParams(step_period_s=2.2, step_height_m=0.05),
}
