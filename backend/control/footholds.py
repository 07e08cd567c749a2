"""Foothold queries: where a foot is expected to meet the ground, and where it may stand.

Functions of the planner's state (``GaitPlanner``): the expected ground (flat,
the terrain map with touch-down sensing, or the plane through the footholds),
footholds moved off the map's holes and edges, a swing's lift over its way,
the body's height and slope pitch over its footholds. No function changes
the planner, except that the footholds' plane is cached on it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from backend.control.local_ground import GroundPlane, fit_ground_plane
from backend.control.step import (
    EDGE_MARGIN_M,
    EDGE_STEP_M,
    FOOTHOLD_SEARCH_STEP_M,
    HOLE_MARGIN_M,
    MAX_EDGE_SHIFT_M,
    MAX_FOOTHOLD_SHIFT_M,
    MAX_SEEK_DEPTH_M,
    MIN_LIFT_M,
    SWING_CLEARANCE_M,
)
from robot_model.rotations import Array

if TYPE_CHECKING:
    from backend.control.planner import GaitPlanner


def offsets_nearest_first(radius_m: float, step_m: float) -> Array:
    """The grid points (n, 2) within ``radius_m`` of the origin, ``step_m`` apart, origin excluded, nearest first."""
    k = round(radius_m / step_m)
    i, j = np.mgrid[-k : k + 1, -k : k + 1].reshape(2, -1)
    d2 = i * i + j * j
    keep = (d2 > 0) & (d2 <= k * k)
    order = np.argsort(d2[keep], kind="stable")
    return step_m * np.column_stack([i[keep], j[keep]])[order].astype(float)


EDGE_OFFSETS = offsets_nearest_first(MAX_EDGE_SHIFT_M, FOOTHOLD_SEARCH_STEP_M)


def expected_ground_z(p: GaitPlanner, xy_m: Array) -> float:
    """Where a foot at ``xy_m`` is expected to meet the ground (foot-sphere centre z): the flat ground the
    plan trusts, also walking blind (touch-down sensing finds the ground; rubble lies on a floor); with a
    map the map's height, or where it lacks the spot the plane through the footholds (feet at their
    measured positions; backend.control.local_ground), which carries a slope on ahead. A hole deeper than
    a foot can seek (the gap's trench) is no foothold: the swings step off it (``_off_holes``), and where
    no solid spot is near, this plans on the plane (planned at the trench's bottom, the robot fell into
    it at 2.1 m on gap.pcd, measured)."""
    if p._landing_depth_m is None or not p._mapped:
        return p._ground_z
    assert p._map is not None
    z = float(p._map.foot_z(np.asarray(xy_m, dtype=float)[:2])[0])
    plane = ground_plane(
        p,
    ).height_at(xy_m)
    return z if math.isfinite(z) and z > plane - MAX_SEEK_DEPTH_M else plane


def ground_plane(p: GaitPlanner) -> GroundPlane:
    """The plane through the footholds as they stand, fitted once per change of them (a step's planning
    asks for it for every candidate and swing leg)."""
    feet = p.footholds_w_m
    key = feet.tobytes()
    if key != p._plane_key:
        p._plane, p._plane_key = fit_ground_plane(feet), key
    assert p._plane is not None
    return p._plane


def over_hole(p: GaitPlanner, xy_m: Array) -> bool:
    """With a map: part of a foothold at ``xy_m`` (within HOLE_MARGIN_M of the foot) drops deeper than a
    foot can seek below the footholds' plane."""
    if p._landing_depth_m is None or not p._mapped:
        return False
    assert p._map is not None
    lowest = p._map.lowest_z(xy_m, p.geom.leg.foot_radius_m + HOLE_MARGIN_M)
    return (
        math.isfinite(lowest)
        and lowest
        < ground_plane(
            p,
        ).height_at(xy_m)
        - MAX_SEEK_DEPTH_M
    )


def off_holes(p: GaitPlanner, xy_m: Array, heading: Array) -> Array:
    """A foothold moved along the heading (nearest first, either way, up to MAX_FOOTHOLD_SHIFT_M) off a hole
    the map shows; unmoved when it is on solid ground or no nearby spot is."""
    if not over_hole(p, xy_m):
        return xy_m
    for k in range(1, round(MAX_FOOTHOLD_SHIFT_M / FOOTHOLD_SEARCH_STEP_M) + 1):
        for sign in (-1.0, 1.0):
            candidate = xy_m + sign * k * FOOTHOLD_SEARCH_STEP_M * heading
            if not over_hole(p, candidate):
                return candidate
    return xy_m


def off_edges(p: GaitPlanner, xy_m: Array) -> Array:
    """With a map: a foothold moved (nearest first, at most MAX_EDGE_SHIFT_M) off a brick's edge, where
    the map under the foot and EDGE_MARGIN_M around it spans more than EDGE_STEP_M (a ball foot on an
    edge slides off it as it loads); unmoved on even ground or when no even spot is near."""
    if p._landing_depth_m is None or not p._mapped:
        return xy_m
    assert p._map is not None
    radius = p.geom.leg.foot_radius_m + EDGE_MARGIN_M
    if not p._map.height_range(xy_m, radius)[0] > EDGE_STEP_M:
        return xy_m
    candidates = xy_m + EDGE_OFFSETS
    spans = p._map.height_range(candidates, radius)
    even = np.flatnonzero(spans <= EDGE_STEP_M)
    return candidates[even[0]] if even.size else xy_m


def swing_over_line_m(p: GaitPlanner, start_w_m: Array, end_w_m: Array, step_height_m: float) -> float | None:
    """With a map, a walking swing's lift over the straight line from its start to its end: the step
    height, or SWING_CLEARANCE_M over whatever the map shows above that line on the way; None where the
    way is unmapped (:func:`swing_apex_z` decides there)."""
    if not p._mapped:
        return None
    assert p._map is not None
    fractions, ground = p._map.path_z(start_w_m[:2], end_w_m[:2])
    if not np.isfinite(ground).all():
        return None
    line = start_w_m[2] + fractions * (end_w_m[2] - start_w_m[2])
    return max(step_height_m, MIN_LIFT_M, float(np.max(ground - line)) + SWING_CLEARANCE_M)


def swing_apex_z(
    p: GaitPlanner, start_w_m: Array, target_xy_m: Array, ground_z_m: float, step_height_m: float
) -> float:
    """A sensing swing's apex: ``step_height_m`` over the expected ground at its end, MIN_LIFT_M over its
    start, and SWING_CLEARANCE_M over whatever the map shows on its way."""
    apex = max(float(start_w_m[2]) + MIN_LIFT_M, ground_z_m + step_height_m)
    if p._mapped:
        assert p._map is not None
        top = p._map.path_top_z(start_w_m[:2], target_xy_m)
        if math.isfinite(top):
            apex = max(apex, top + SWING_CLEARANCE_M)
    return apex


def slope_pitch(p: GaitPlanner, yaw_rad: float) -> float:
    """The body's rpy pitch on the local ground [rad] (nose up on an up-slope): the plane's slope along
    the heading beyond the deadband, times the gain; 0 without touch-down sensing and a map (flat ground,
    or blind on rubble, whose footholds' random tilts are no slope)."""
    if p._landing_depth_m is None or not p._mapped:
        return 0.0
    gradient = ground_plane(
        p,
    ).gradient
    slope = math.atan(gradient[0] * math.cos(yaw_rad) + gradient[1] * math.sin(yaw_rad))
    excess = max(abs(slope) - math.radians(p.config.slope_pitch_deadband_deg), 0.0)
    return -math.copysign(p.config.slope_pitch_gain * excess, slope)


def body_z(p: GaitPlanner, body_height_m: float, body_xy_m: Array) -> float:
    """The body's planned z: ``body_height_m`` above the ground under ``body_xy_m``: the flat ground the
    plan trusts; with touch-down sensing and a map the plane through the footholds (what the legs stand
    on, not a brick the map shows under the belly); blind, the footholds' mean height."""
    if p._landing_depth_m is None:
        return body_height_m
    if p._mapped:
        return (
            body_height_m
            + ground_plane(
                p,
            ).height_at(body_xy_m)
            - p._ground_z
        )
    return body_height_m + float(np.mean(p.footholds_w_m[:, 2])) - p._ground_z  # blind: the mean foothold
