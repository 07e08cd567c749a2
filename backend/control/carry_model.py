"""Carrying gaits' models (paper 4.1.2, eqs 10-16): the payload, the COG of robot and payload and its
Jacobian, and support polygons moved inward by a margin. Pure numpy, no state.

Mass model with payload: c_s = (M c + m_p g) / (M + m_p), g the payload COM
(the mean of the holding feet plus a body-fixed offset); its Jacobian is
(M J_c + m_p J_g) / (M + m_p), J_g = mean over holding legs of
[I, -S(g - p0), Jbar_i] (eq 5 at the grip point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.control.stability import convex_hull, edge_distances
from robot_model.geometry import N_LEGS, RobotGeometry
from robot_model.kernels import cog_world_of_feet
from robot_model.kinematics import body_ik, jbar
from robot_model.mass import cog_jacobian
from robot_model.rotations import Array, skew

TWO_LEGS = (0, 1)  # carrying with two legs: the front pair, legs 1 and 2 (paper Fig. 9)
# Payload COM relative to the mean of its holding feet, body frame [m]: the 5 kg object sits in a
# gripper 8 cm above the foot centre; the box's centre is 14 cm above the feet, midway between them.
PAYLOAD_ONE_OFFSET_M = (0.0, 0.0, 0.08)
PAYLOAD_TWO_OFFSET_M = (0.0, 0.0, 0.14)
PAYLOAD_ONE_HALF_SIZE_M = (0.05, 0.05, 0.05)
PAYLOAD_TWO_HALF_SIZE_M = (0.12, 0.40, 0.10)


@dataclass(frozen=True)
class Payload:
    """An object held by ``legs`` (indices): mass [kg] and its COM relative to the mean of their feet
    (body frame, (3,) [m])."""

    mass_kg: float
    legs: tuple[int, ...]
    offset_body_m: tuple[float, float, float]
    half_size_m: tuple[float, float, float]  # the box the simulation makes of it

    def __post_init__(self) -> None:
        if isinstance(self.mass_kg, bool) or not (
            isinstance(self.mass_kg, int | float) and math.isfinite(self.mass_kg) and self.mass_kg >= 0.0
        ):
            raise ValueError(f"payload mass must be a finite number >= 0 kg, got {self.mass_kg!r}")
        if not self.legs or any(not (isinstance(leg, int) and 0 <= leg < N_LEGS) for leg in self.legs):
            raise ValueError(f"payload legs must be indices in 0..{N_LEGS - 1}, got {self.legs!r}")

    def grip_w(self, R0: Array, feet_w_m: Array) -> Array:
        """Payload COM in the world (3,) [m] for feet (6, 3) and body rotation R0."""
        return np.asarray(feet_w_m, dtype=float)[list(self.legs)].mean(axis=0) + R0 @ np.array(self.offset_body_m)


# --- mass model with payload -------------------------------------------------------------------


def cog_with_payload(geom: RobotGeometry, p0: Array, R0: Array, feet_w_m: Array, payload: Payload | None) -> Array:
    """COG of robot and payload (3,) [m]: (M c + m_p g) / (M + m_p), the legs by IK to ``feet_w_m``."""
    c = cog_world_of_feet(geom, p0, R0, feet_w_m)  # compiled cog_world(body_ik(...))
    if payload is None or payload.mass_kg == 0.0:
        return c
    m_r, m_p = geom.total_mass_kg, payload.mass_kg
    return (m_r * c + m_p * payload.grip_w(R0, feet_w_m)) / (m_r + m_p)


def cog_jacobian_with_payload(
    geom: RobotGeometry, p0: Array, R0: Array, feet_w_m: Array, payload: Payload | None
) -> Array:
    """Jacobian (3, 24) of :func:`cog_with_payload` in [v0; w0; q'] (see the module docstring)."""
    pose = body_ik(geom, p0, R0, feet_w_m)
    jac = cog_jacobian(geom, p0, R0, pose)
    if payload is None or payload.mass_kg == 0.0:
        return jac
    grip = payload.grip_w(R0, feet_w_m)
    jbars = jbar(geom, R0, pose)  # (6, 3, 3)
    j_grip = np.zeros_like(jac)
    j_grip[:, :3] = np.eye(3)
    j_grip[:, 3:6] = -skew(grip - np.asarray(p0, dtype=float))
    for leg in payload.legs:
        j_grip[:, 6 + 3 * leg : 9 + 3 * leg] += jbars[leg] / len(payload.legs)
    m_r, m_p = geom.total_mass_kg, payload.mass_kg
    return (m_r * jac + m_p * j_grip) / (m_r + m_p)


# --- support polygons ------------------------------------------------------------------------------


def shrunk_polygon(hull: Array, margin_m: float) -> Array | None:
    """The counter-clockwise convex polygon (m, 2) moved ``margin_m`` inward (None when nothing is left)."""
    n = len(hull)
    if n < 3:
        return None
    a, b = hull, np.roll(hull, -1, axis=0)
    edge = b - a
    inward = np.column_stack([-edge[:, 1], edge[:, 0]]) / np.hypot(edge[:, 0], edge[:, 1])[:, None]
    offset = a + margin_m * inward  # a point on each moved edge
    vertices = []
    for j in range(n):  # vertex between moved edge j-1 and edge j
        p, d = offset[j - 1], edge[j - 1]
        q, e = offset[j], edge[j]
        det = d[0] * (-e[1]) - d[1] * (-e[0])
        if abs(det) < 1e-12:
            return None
        s = ((q - p)[0] * (-e[1]) - (q - p)[1] * (-e[0])) / det
        vertices.append(p + s * d)
    shrunk = np.array(vertices)
    area = 0.5 * float(np.sum(shrunk[:, 0] * np.roll(shrunk[:, 1], -1) - np.roll(shrunk[:, 0], -1) * shrunk[:, 1]))
    if area <= 0.0 or edge_distances(shrunk.mean(axis=0), hull).min() < margin_m - 1e-9:
        return None
    return shrunk


def closest_point_in(polygon: Array, point: Array) -> Array:
    """The point of a counter-clockwise convex polygon (m, 2) nearest to ``point`` (itself when inside)."""
    p = np.asarray(point, dtype=float)
    if edge_distances(p, polygon).min() >= 0.0:
        return p.copy()
    best, best_d = polygon[0], math.inf
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        t = float(np.clip(np.dot(p - a, b - a) / max(float(np.dot(b - a, b - a)), 1e-12), 0.0, 1.0))
        q = a + t * (b - a)
        d = float(np.hypot(*(p - q)))
        if d < best_d:
            best, best_d = q, d
    return np.array(best)


def cog_target(feet_xy: Array, supports: frozenset[int], wanted_xy: Array, margin_m: float) -> Array | None:
    """Where the COG should go: the point at least ``margin_m`` inside the supports' polygon nearest to
    ``wanted_xy`` (None when the polygon is too small for the margin)."""
    polygon = shrunk_polygon(convex_hull(np.asarray(feet_xy)[sorted(supports)]), margin_m)
    return None if polygon is None else closest_point_in(polygon, wanted_xy)
