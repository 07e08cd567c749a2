"""Stairs planning (paper 4.1.1): tread profile, footholds on the treads, body height and pitch.

The planner walks the climbing-stairs gait (``Gait.STAIRS``) with this module's
help once it knows the stairs (:class:`StairProfile`, from the map's detected
stairs or from given dimensions). Along the stairs' heading ``u`` the ground is
a step function of the distance s = u . (xy - origin):

    h(s) = base + sum_k rise_k [s >= s_k]          (risers at s_k, signed rises)

Footholds: a swing foot aims where the planner would put it (under its hip at
the middle of its coming stance, with the body pitched), then its s is moved to
the nearest *safe* part of a tread, at least ``edge_margin_m`` from every
riser (so never on a nosing nor against a riser face), at the tread's height.

Body: with the feet at their nominal body-frame offsets x_i (legs 1..6), the
smoothed profile g(s) = (1/w) int_{-w/2}^{w/2} h(s + u) du (w = one run, so g
is continuous) is sampled under the feet, g_i = g(s_i), and fitted with a line
g ~ a + b x_i (least squares over the six feet). The hip plane goes
``body_height_m`` above a (the fit under the body centre) and the body pitches
by  theta = -pitch_gain * atan(b)  (rpy pitch about body y, nose up when b > 0),
so each foot deviates from its nominal offset by only its tread's offset from
the fitted line (at most ~rise/2) instead of the whole height difference
between front and rear feet (~1 m of stairs: 0.4 m at 0.12 / 0.30).

The swing apex clears the highest tread between lift-off and touch-down by the
gait's ``step_height_m``, so the lift follows the rise.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from backend.control.gaits import DEFAULT_PARAMS, PHASE_TABLES, Gait, GaitParams
from backend.params import tunable, validate
from backend.perception.elevation import ElevationMap
from backend.perception.stairs import StairConfig, detect_stairs, height_profile
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.kinematics import body_ik
from robot_model.mass import cog_world
from robot_model.rotations import Array

# Hip-plane height above the fitted tread line for a rise: higher stairs need a higher body, since a
# swing foot lifts a rise plus the clearance from behind its nominal foothold, where the leg reaches
# least far up. 0.65 + 2 x rise: 0.85 m at 0.10, 0.89 m at 0.12, 0.91 m at 0.13 (each checked with the
# planner along a whole staircase); clipped to the gait's body height range.
BODY_HEIGHT_BASE_M = 0.65
BODY_HEIGHT_PER_RISE = 2.0
MIN_STAIRS_BODY_HEIGHT_M = 0.85
MAX_STAIRS_BODY_HEIGHT_M = 0.92
MAP_MIN_STEPS = 2  # fewer risers in a map are a step, not stairs: give the dimensions instead
TREAD_EDGE_M = 0.06  # a tread's height is measured this far from its risers (scanned risers are slopes)
TREAD_LOOK_M = 0.4  # ... and before the first riser / after the last over this length
ON_STAIRS_HEIGHT_M = 0.03  # footholds this far apart in height: the robot stands on stairs
ON_STAIRS_PITCH_RAD = math.radians(2.0)  # or its body is pitched this much (planned)
STAIRS_STEP_PERIOD_S = 3.0  # a 0.15 m lift in 30 % of the swing at the 0.3 m/s screw speed needs ~0.9 s
STAIRS_CLEARANCE_M = 0.03  # swing apex above the highest tread it passes
# Auto gait: the stairs gait from when a riser comes within this distance of the feet (front or rear)
# until the last one is this far behind them.
STAIRS_APPROACH_M = 0.4


@dataclass(frozen=True, kw_only=True)
class StairsConfig:
    """Tunables of the stairs planning."""

    edge_margin_m: float = tunable(0.07, 0.03, 0.15, 0.005, "m")  # foot-sphere centre to a riser line
    pitch_gain: float = tunable(1.0, 0.0, 1.2, 0.05)  # of the fitted stair slope the body pitches by
    # Footholds centred this far ahead of the COG going up (behind it going down). The window, for a
    # stride of one run (d = run / 4 per step): the COG must stay behind the line 3-6 while the front
    # pair swings (A + d/2 > 0) and ahead of the line 4-6 (3-5) while leg 5 (4) swings (A < ~0.23 m):
    # 0.08 m: in MuJoCo the observer's margin stayed >= 0.027 up and down (0.10 m let it touch 0 once).
    support_shift_m: float = tunable(0.08, 0.0, 0.2, 0.01, "m")
    descent_shift_m: float = tunable(0.15, 0.0, 0.2, 0.01, "m")  # support_shift_m going down (behind the COG)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class StairProfile:
    """Treads along a heading: risers at distances ``riser_s_m`` (increasing) from ``origin_xy_m`` along
    ``heading_rad``, each changing the height by its signed ``rise_m``; ``base_z_m`` before the first.
    No risers: flat ground (the stairs gait walks on it with the same footholds and timing)."""

    origin_xy_m: tuple[float, float]
    heading_rad: float
    riser_s_m: tuple[float, ...]
    rise_m: tuple[float, ...]
    base_z_m: float = 0.0

    def __post_init__(self) -> None:
        s = np.asarray(self.riser_s_m, dtype=float)
        if len(self.riser_s_m) != len(self.rise_m):
            raise ValueError("a stair profile needs one signed rise per riser")
        values = (*self.origin_xy_m, self.heading_rad, self.base_z_m, *self.riser_s_m, *self.rise_m)
        if not all(math.isfinite(v) for v in values):
            raise ValueError("stair profile values must be finite")
        if len(s) > 1 and np.any(np.diff(s) <= 0.0):
            raise ValueError("risers must be in increasing order along the heading")

    @property
    def direction(self) -> Array:
        return np.array([math.cos(self.heading_rad), math.sin(self.heading_rad)])

    @property
    def min_run_m(self) -> float:
        """The shortest tread between two risers (inf with one riser)."""
        return float(np.diff(self.riser_s_m).min()) if len(self.riser_s_m) > 1 else math.inf

    def along_m(self, xy_m: Array) -> Array:
        """s of points (..., 2) [m]."""
        return (np.asarray(xy_m, dtype=float) - np.asarray(self.origin_xy_m)) @ self.direction

    def height_m(self, s_m: Array) -> Array:
        """h(s): the tread height at s (a riser belongs to the tread after it)."""
        s = np.asarray(s_m, dtype=float)[..., None]
        return self.base_z_m + np.sum(np.asarray(self.rise_m) * (s >= np.asarray(self.riser_s_m)), axis=-1)

    def smoothed_height_m(self, s_m: Array, window_m: float) -> Array:
        """g(s): h averaged over [s - w/2, s + w/2]; each riser becomes a ramp of length w."""
        s = np.asarray(s_m, dtype=float)[..., None]
        ramp = np.clip((s + 0.5 * window_m - np.asarray(self.riser_s_m)) / window_m, 0.0, 1.0)
        return self.base_z_m + np.sum(np.asarray(self.rise_m) * ramp, axis=-1)

    def tread_index(self, s_m: float) -> int:
        """Which tread s lies on: 0 before the first riser, k after the k-th."""
        return int(np.searchsorted(np.asarray(self.riser_s_m), s_m, side="right"))

    def safe_s_m(self, s_m: float, margin_m: float, from_s_m: float | None = None, forward: bool = True) -> float:
        """The nearest s at least ``margin_m`` from every riser (on a tread, not on its edges); with
        ``from_s_m`` (where the foot lifts off), only on treads at most one riser away from there, and an
        aim on an edge goes on the way the foot moves (``forward``) or back."""
        risers = np.asarray(self.riser_s_m)
        lo = np.concatenate([[-math.inf], risers + margin_m])
        hi = np.concatenate([risers - margin_m, [math.inf]])
        ok = hi >= lo  # treads shorter than two margins have no safe part
        if from_s_m is not None:
            near = np.abs(np.arange(len(lo)) - self.tread_index(from_s_m)) <= 1
            ok = ok & near if (ok & near).any() else ok
        nearest = np.clip(s_m, lo[ok], hi[ok])
        if from_s_m is not None and s_m != from_s_m:
            way = (s_m - from_s_m) * (1.0 if forward else -1.0)
            preferred = nearest[(nearest - s_m) * way >= 0.0]
            if len(preferred):
                nearest = preferred
        return float(nearest[np.argmin(np.abs(nearest - s_m))])

    def highest_between_m(self, s0_m: float, s1_m: float) -> float:
        """The highest tread under [min(s0, s1), max(s0, s1)]."""
        a, b = min(s0_m, s1_m), max(s0_m, s1_m)
        inside = [s for s in self.riser_s_m if a < s <= b]
        return float(np.max(self.height_m(np.array([a, b, *inside]))))


FLAT = StairProfile((0.0, 0.0), 0.0, (), ())  # no stairs known: flat ground at z = 0


def body_pose_on_stairs(
    profile: StairProfile,
    geom: RobotGeometry,
    xy_m: Array,
    yaw_rad: float,
    body_height_m: float,
    pitch_gain: float,
    lookahead_m: float = 0.0,
) -> tuple[float, float]:
    """(hip-plane z [m], rpy pitch [rad]) for the body at (x, y, yaw): the line fit of the module docstring,
    with g sampled ``lookahead_m`` ahead of each foot (along the body's x). Half a run ahead centres each
    leg between the tread it stands on and the one it steps to next (up or down)."""
    nominal = geom.nominal_feet_in_body[:, :2] + np.array([lookahead_m, 0.0])
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    feet_xy = np.asarray(xy_m, dtype=float)[:2] + nominal @ np.array([[c, -s], [s, c]]).T
    window = min(profile.min_run_m, 2.0 * float(np.abs(nominal[:, 0]).max()))
    g = profile.smoothed_height_m(profile.along_m(feet_xy), window)
    A = np.column_stack([np.ones(N_LEGS), nominal[:, 0]])
    (a, b), *_ = np.linalg.lstsq(A, g, rcond=None)
    return float(a + body_height_m), float(-pitch_gain * math.atan(b))


def nominal_cog_in_body(geom: RobotGeometry) -> Array:
    """Eq (10) for the nominal stance: the whole robot's COG in the body frame (3,) [m]."""
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    feet = geom.nominal_feet_in_body + p0
    return cog_world(geom, p0, np.eye(3), body_ik(geom, p0, np.eye(3), feet)) - p0


def aim_foot_xy(
    geom: RobotGeometry,
    leg: int,
    body_pos_w_m: Array,
    yaw_rad: float,
    pitch_rad: float,
    cog_body_m: Array,
    shift_m: float,
) -> Array:
    """Where a foot aims (x, y): its nominal offset (x, y) from the COG plus ``shift_m`` along the body's
    heading, the COG being ``cog_body_m`` (body frame) of a body at ``body_pos_w_m`` (3,) pitched by
    ``pitch_rad``. Pitching moves the COG (it hangs below the hip plane), so the feet follow it."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cog = (
        np.asarray(body_pos_w_m, dtype=float)
        + yaw @ np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]]) @ cog_body_m
    )
    offset = yaw @ (geom.nominal_feet_in_body[leg] + np.array([shift_m, 0.0, 0.0]))
    return cog[:2] + offset[:2]


def foothold_on_stairs(
    profile: StairProfile,
    foot_xy_m: Array,
    foot_radius_m: float,
    margin_m: float,
    from_xy_m: Array | None = None,
    forward: bool = True,
) -> Array:
    """The foothold (foot-sphere centre, (3,)) nearest to the aimed point, on a tread's safe part; with
    ``from_xy_m`` (lift-off) at most one riser from there, so that a swing climbs one step at most. An
    aim on an edge moves ahead (``forward``: the foot lags less at its next swing) or back."""
    xy = np.asarray(foot_xy_m, dtype=float)[:2]
    s = float(profile.along_m(xy))
    start = None if from_xy_m is None else float(profile.along_m(np.asarray(from_xy_m, dtype=float)[:2]))
    safe = profile.safe_s_m(s, margin_m, start, forward)
    xy = xy + (safe - s) * profile.direction
    return np.array([xy[0], xy[1], float(profile.height_m(safe)) + foot_radius_m])


def swing_apex_m(
    profile: StairProfile, start_w_m: Array, end_w_m: Array, foot_radius_m: float, clear_m: float
) -> float:
    """Swing apex z: ``clear_m`` above the highest tread between start and end (and above both)."""
    top = profile.highest_between_m(float(profile.along_m(start_w_m[:2])), float(profile.along_m(end_w_m[:2])))
    return max(top + foot_radius_m, float(start_w_m[2]), float(end_w_m[2])) + clear_m


# Going down the COG is ahead of the feet's centre instead of behind: the front legs swing one by one
# and the rear pair together, while the middle feet are far behind (late in their stance), so the COG
# is well ahead of the line 3-6 when 4 and 5 lift. Step k of the climbing table (gaits.py) becomes
# step k of this one (cyclically still two 4+2 steps, then two 5+1): legs 3+6, 2, 1, then 4+5.
DESCENT_STEPS = (frozenset({2, 5}), frozenset({1}), frozenset({0}), frozenset({3, 4}))


def descending(profile: StairProfile, body_xy_m: Array, yaw_rad: float, rear_reach_m: float) -> bool:
    """Whether the next riser still ahead of the rear feet (``rear_reach_m`` behind the body) goes down.
    Past the stairs, or before them, the robot counts as climbing (the table as it is)."""
    heading = np.array([math.cos(yaw_rad), math.sin(yaw_rad)]) @ profile.direction
    s_rear = float(profile.along_m(np.asarray(body_xy_m, dtype=float)[:2])) - math.copysign(rear_reach_m, heading)
    ahead = [rise for s, rise in zip(profile.riser_s_m, profile.rise_m, strict=True) if (s - s_rear) * heading > 0.0]
    if not ahead:
        return False
    first = ahead[0] if heading > 0 else ahead[-1]
    return bool(first * heading < 0.0)


def swing_legs_for(step_index: int, down: bool) -> frozenset[int]:
    """The legs of step ``step_index`` of the stairs-gait cycle: the table's going up, DESCENT_STEPS down."""
    return DESCENT_STEPS[step_index] if down else PHASE_TABLES[Gait.STAIRS].steps[step_index]


def body_height_for_rise_m(rise_m: float) -> float:
    """The stairs gait's hip-plane height above the tread line for stairs of this rise [m]."""
    height = BODY_HEIGHT_BASE_M + BODY_HEIGHT_PER_RISE * abs(rise_m)
    return min(max(height, MIN_STAIRS_BODY_HEIGHT_M), MAX_STAIRS_BODY_HEIGHT_M)


def on_stairs(feet_w_m: Array, pitch_rad: float) -> bool:
    """Whether the robot stands on stairs: footholds at different tread heights, or the body pitched."""
    z = np.asarray(feet_w_m, dtype=float)[:, 2]
    return bool(float(z.max() - z.min()) > ON_STAIRS_HEIGHT_M or abs(pitch_rad) > ON_STAIRS_PITCH_RAD)


def profile_from_map(elevation: ElevationMap, start_xy_m: tuple[float, float], heading_rad: float) -> StairProfile:
    """The stairs ahead as the map shows them: the staircase going up along ``heading_rad`` through
    ``start_xy_m`` (perception's count, rise, riser positions), and one going down further on (the
    staircase seen going up the other way) when there is one. The base and the rises are the treads'
    heights in the map (:func:`_tread_heights`).

    Raises ValueError when the map shows no stairs up ahead (perception needs MAP_MIN_STEPS risers).
    """
    config = StairConfig(min_steps=MAP_MIN_STEPS)
    up = detect_stairs(elevation, heading_rad=heading_rad, centre_xy=start_xy_m, config=config)
    if up is None or up.rise_m <= 0.0:
        raise ValueError(f"the map shows no stairs going up ahead (at least {MAP_MIN_STEPS} steps)")
    risers = [float(s) for s in up.riser_positions_m]
    rises = [float(up.rise_m)] * up.count
    down = detect_stairs(elevation, heading_rad=heading_rad + math.pi, centre_xy=start_xy_m, config=config)
    if down is not None and down.rise_m > 0.0 and -max(down.riser_positions_m) > risers[-1]:
        risers += sorted(-float(s) for s in down.riser_positions_m)
        rises += [-float(down.rise_m)] * down.count
    base, rises = _tread_heights(elevation, start_xy_m, heading_rad, config.band_width_m, risers, rises)
    origin = (float(start_xy_m[0]), float(start_xy_m[1]))
    return StairProfile(origin, float(heading_rad), tuple(risers), tuple(rises), base_z_m=base)


def _tread_heights(
    elevation: ElevationMap,
    start_xy_m: tuple[float, float],
    heading_rad: float,
    band_width_m: float,
    risers: list[float],
    rises: list[float],
) -> tuple[float, list[float]]:
    """(base height, signed rises) from the map's median height on each tread, away from its risers.

    A scanned map's treads are not at 0, rise, 2 rise ...: measured on stairs.ply the ground stood ~1 cm
    above the profile's 0 and the first tread 1 cm above the median rise, so the trusted stairs plan put
    every foot 1-1.7 cm into the treads. A tread that cannot be measured, or a rise more than half off
    the staircase's median, keeps the median (base 0 when the ground before the stairs is unknown).
    """
    s, h = height_profile(elevation, start_xy_m, heading_rad, band_width_m)
    ends = [risers[0] - TREAD_LOOK_M, *risers, risers[-1] + TREAD_LOOK_M]
    heights: list[float | None] = []
    for a, b in itertools.pairwise(ends):
        sel = (s >= a + TREAD_EDGE_M) & (s <= b - TREAD_EDGE_M) & np.isfinite(h)
        heights.append(float(np.median(h[sel])) if sel.any() else None)
    if heights[0] is None:
        return 0.0, rises
    measured = list(rises)
    for k, rise in enumerate(rises):
        lower, upper = heights[k], heights[k + 1]
        if lower is not None and upper is not None and abs(upper - lower - rise) <= 0.5 * abs(rise):
            measured[k] = upper - lower
    return heights[0], measured


def stairs_params(rise_m: float, run_m: float, step_period_s: float = STAIRS_STEP_PERIOD_S) -> GaitParams:
    """The stairs gait's parameters for stairs of this rise and run: the body height for the rise, the
    clearance above the treads, and a stride limit of 3/4 of a run (three stance steps of four), so the
    body advances one run per cycle, whatever faster speed is asked for."""
    stance_share = PHASE_TABLES[Gait.STAIRS].duty_factor
    stride = min(stance_share * run_m, DEFAULT_PARAMS[Gait.STAIRS].stride_limit_m)
    return GaitParams(
        step_period_s=step_period_s,
        step_height_m=STAIRS_CLEARANCE_M,
        body_height_m=body_height_for_rise_m(rise_m),
        stride_limit_m=stride,
    )


def stairs_near(profile: StairProfile, body_xy_m: Array, reach_m: float) -> bool:
    """Whether a riser lies within ``reach_m`` + STAIRS_APPROACH_M of the body along the stairs (the feet
    reach ``reach_m`` ahead and behind it): the auto gait walks the stairs gait there."""
    if not profile.riser_s_m:
        return False
    s = float(profile.along_m(np.asarray(body_xy_m, dtype=float)[:2]))
    return bool(np.any(np.abs(np.asarray(profile.riser_s_m) - s) < reach_m + STAIRS_APPROACH_M))


def stairs_in_map(elevation: ElevationMap, start_xy_yaw: tuple[float, float, float]) -> StairProfile | None:
    """The stairs the map shows ahead of a start pose (:func:`profile_from_map`), or None when it shows none."""
    try:
        return profile_from_map(elevation, start_xy_yaw[:2], start_xy_yaw[2])
    except ValueError:
        return None
