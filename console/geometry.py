"""Pure helpers for drawing the robot and its world: quaternions, primitive meshes, colour maps.

No viser and no Zenoh here, so every function is testable as math. Quaternions are
``[w, x, y, z]`` (docs/protocol.md); poses are ``(position (3,), quaternion (4,))``
or batched arrays ``(N, 3)`` and ``(N, 4)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

Array = np.ndarray

FORCE_ARROW_M_PER_N = 1.5e-3  # a 290 N foot force (a standing middle leg) draws as a 0.43 m arrow
ICOSPHERE_SUBDIVISIONS = 2
CYLINDER_SEGMENTS = 16


# ---------------------------------------------------------------- quaternions


def quat_multiply(a: Array, b: Array) -> Array:
    """Hamilton product a * b of [w, x, y, z] quaternions, broadcast over leading axes."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_rotate(q: Array, v: Array) -> Array:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4): v' = q v q*."""
    q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def compose_poses(pos_a: Array, quat_a: Array, pos_b: Array, quat_b: Array) -> tuple[Array, Array]:
    """World pose of frame b given in frame a: p = p_a + R_a p_b, q = q_a q_b (broadcast)."""
    return np.asarray(pos_a) + quat_rotate(quat_a, pos_b), quat_multiply(quat_a, quat_b)


def quat_about_z(yaw_rad: float) -> Array:
    return np.array([math.cos(yaw_rad / 2.0), 0.0, 0.0, math.sin(yaw_rad / 2.0)])


def yaw_of(quat_wxyz: Array) -> float:
    """Heading [rad] of the body x axis projected on the ground."""
    x_axis = quat_rotate(quat_wxyz, np.array([1.0, 0.0, 0.0]))
    return math.atan2(x_axis[1], x_axis[0])


# ---------------------------------------------------------------- primitive meshes (vertices (V, 3), faces (F, 3))


def box_mesh(half_size: Array) -> tuple[Array, Array]:
    hx, hy, hz = half_size
    corners = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    # corner index = 4*ix + 2*iy + iz; two outward triangles per face
    faces = np.array(
        [
            [0, 1, 3], [0, 3, 2],  # -x
            [4, 6, 7], [4, 7, 5],  # +x
            [0, 4, 5], [0, 5, 1],  # -y
            [2, 3, 7], [2, 7, 6],  # +y
            [0, 2, 6], [0, 6, 4],  # -z
            [1, 5, 7], [1, 7, 3],  # +z
        ]
    )  # fmt: skip
    return corners.astype(float), faces


def icosphere_mesh(radius: float, subdivisions: int = ICOSPHERE_SUBDIVISIONS) -> tuple[Array, Array]:
    g = (1.0 + math.sqrt(5.0)) / 2.0
    verts = [[-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0], [0, -1, g], [0, 1, g],
             [0, -1, -g], [0, 1, -g], [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1]]  # fmt: skip
    faces = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
             [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
             [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]  # fmt: skip
    vertices = [np.array(v, dtype=float) / np.linalg.norm(v) for v in verts]
    for _ in range(subdivisions):
        faces = _subdivide(vertices, faces)
    return np.array(vertices) * radius, np.array(faces)


def _subdivide(vertices: list[Array], faces: list[list[int]]) -> list[list[int]]:
    """Split each triangle in four, new vertices pushed out to the unit sphere (appended to ``vertices``)."""
    midpoint: dict[tuple[int, int], int] = {}

    def middle(i: int, j: int) -> int:
        key = (min(i, j), max(i, j))
        if key not in midpoint:
            m = vertices[i] + vertices[j]
            vertices.append(m / np.linalg.norm(m))
            midpoint[key] = len(vertices) - 1
        return midpoint[key]

    refined = []
    for a, b, c in faces:
        ab, bc, ca = middle(a, b), middle(b, c), middle(c, a)
        refined += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
    return refined


def cylinder_mesh(radius: float, half_length: float, segments: int = CYLINDER_SEGMENTS) -> tuple[Array, Array]:
    """Closed cylinder along the local z axis, centred at the origin."""
    angles = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1)
    bottom = np.column_stack([ring, np.full(segments, -half_length)])
    top = np.column_stack([ring, np.full(segments, half_length)])
    vertices = np.vstack([bottom, top, [[0.0, 0.0, -half_length], [0.0, 0.0, half_length]]])
    i = np.arange(segments)
    j = (i + 1) % segments
    cb, ct = 2 * segments, 2 * segments + 1
    sides = np.concatenate([np.stack([i, j, j + segments], 1), np.stack([i, j + segments, i + segments], 1)])
    caps = np.concatenate(
        [np.stack([np.full(segments, cb), j, i], 1), np.stack([np.full(segments, ct), i + segments, j + segments], 1)]
    )
    return vertices, np.concatenate([sides, caps])


def capsule_mesh(radius: float, half_length: float, segments: int = CYLINDER_SEGMENTS) -> tuple[Array, Array]:
    """Capsule along local z: a cylinder with hemispherical caps (each sphere half shifted to its end)."""
    sphere_v, sphere_f = icosphere_mesh(radius, 1)
    cyl_v, cyl_f = cylinder_mesh(radius, half_length, segments)
    shifted = sphere_v.copy()
    shifted[:, 2] += np.where(sphere_v[:, 2] >= 0.0, half_length, -half_length)
    return np.vstack([cyl_v, shifted]), np.vstack([cyl_f, sphere_f + len(cyl_v)])


def geom_mesh(geom: dict[str, Any]) -> tuple[Array, Array]:
    """Vertices and faces of one description geom (docs/protocol.md "description"), in the geom's frame."""
    kind = geom["type"]
    if kind == "box":
        return box_mesh(np.asarray(geom["half_size_m"], dtype=float))
    if kind == "sphere":
        return icosphere_mesh(float(geom["radius_m"]))
    if kind == "cylinder":
        return cylinder_mesh(float(geom["radius_m"]), float(geom["half_length_m"]))
    if kind == "capsule":
        return capsule_mesh(float(geom["radius_m"]), float(geom["half_length_m"]))
    if kind == "mesh":
        return np.asarray(geom["vertices_m"], dtype=float), np.asarray(geom["faces"], dtype=np.int64)
    raise ValueError(f"unknown geom type {kind!r}")


def shape_key(geom: dict[str, Any]) -> tuple:
    """Geoms with equal keys share one batched mesh (same shape and colour)."""
    if geom["type"] == "mesh":
        return ("mesh", id(geom))
    dims = tuple(round(float(v), 6) for k in ("radius_m", "half_length_m", "half_size_m") if k in geom
                 for v in np.atleast_1d(geom[k]))  # fmt: skip
    return (geom["type"], dims, tuple(round(float(c), 4) for c in geom["rgba"]))


@dataclass(frozen=True)
class GeomBatch:
    """All geoms of one shape: the mesh once, and per instance its link index and pose in that link."""

    key: tuple
    vertices: Array  # (V, 3) m
    faces: Array  # (F, 3)
    rgb: tuple[int, int, int]
    opacity: float
    link_index: Array  # (N,)
    local_pos: Array  # (N, 3) m, geom in its link frame
    local_quat: Array  # (N, 4)

    def world_poses(self, links: Array) -> tuple[Array, Array]:
        """Instance poses from link poses ``links`` (L, 7) = [x, y, z, qw, qx, qy, qz] (the state's ``links``)."""
        link = np.asarray(links, dtype=float)[self.link_index]
        return compose_poses(link[:, :3], link[:, 3:], self.local_pos, self.local_quat)


def batches_from_description(description: dict[str, Any]) -> list[GeomBatch]:
    """Group the description's geoms by shape (docs/protocol.md "description")."""
    groups: dict[tuple, list[tuple[int, dict[str, Any]]]] = {}
    for index, link in enumerate(description["links"]):
        for geom in link["geoms"]:
            groups.setdefault(shape_key(geom), []).append((index, geom))
    batches = []
    for key, members in groups.items():
        first = members[0][1]
        vertices, faces = geom_mesh(first)
        rgba = first.get("rgba", [0.6, 0.6, 0.6, 1.0])
        batches.append(
            GeomBatch(
                key=key,
                vertices=vertices,
                faces=faces,
                rgb=tuple(round(255 * float(c)) for c in rgba[:3]),  # type: ignore[arg-type]
                opacity=float(rgba[3]) if len(rgba) > 3 else 1.0,
                link_index=np.array([i for i, _ in members]),
                local_pos=np.array([g.get("pos_m", [0.0, 0.0, 0.0]) for _, g in members], dtype=float),
                local_quat=np.array([g.get("quat_wxyz", [1.0, 0.0, 0.0, 0.0]) for _, g in members], dtype=float),
            )
        )
    return batches


# ---------------------------------------------------------------- overlays


def closed_polygon_segments(vertices_xy: Array | None, z: float, slots: int) -> Array:
    """Edges of a closed polygon as ``slots`` line segments (slots, 2, 3); unused slots collapse to a point.

    A fixed count lets one scene handle be mutated in place as the support polygon grows and shrinks.
    """
    out = np.zeros((slots, 2, 3))
    if vertices_xy is None or len(vertices_xy) == 0:
        out[..., 2] = -10.0  # out of sight below the floor
        return out
    pts = np.column_stack([np.asarray(vertices_xy, dtype=float)[:slots], np.full(min(len(vertices_xy), slots), z)])
    n = len(pts)
    out[:n, 0] = pts
    out[:n, 1] = np.roll(pts, -1, axis=0)
    out[n:] = pts[0]
    return out


def force_arrows(feet_m: Array, forces_n: Array, m_per_n: float = FORCE_ARROW_M_PER_N) -> Array:
    """Arrows (N, 2, 3) from each foot along its ground force, ``m_per_n`` metres per newton."""
    feet = np.asarray(feet_m, dtype=float)
    return np.stack([feet, feet + m_per_n * np.asarray(forces_n, dtype=float)], axis=1)


# ---------------------------------------------------------------- colour maps

# Viridis control points (matplotlib's, 9 samples), interpolated linearly.
_VIRIDIS = np.array(
    [[68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
     [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37]], dtype=float
)  # fmt: skip
# Traversability: red (blocked, 0) -> yellow -> green (free, 1).
_TRAVERSABILITY = np.array([[200, 30, 30], [230, 200, 40], [40, 170, 70]], dtype=float)


def _colormap(values: Array, table: Array, lo: float, hi: float) -> Array:
    v = np.asarray(values, dtype=float)
    span = hi - lo if hi > lo else 1.0
    s = np.clip(np.nan_to_num((v - lo) / span, nan=0.0), 0.0, 1.0) * (len(table) - 1)
    i = np.minimum(np.floor(s).astype(int), len(table) - 2)
    f = (s - i)[..., None]
    return np.round(table[i] * (1.0 - f) + table[i + 1] * f).astype(np.uint8)


def height_colors(heights_m: Array, lo: float | None = None, hi: float | None = None) -> Array:
    """Viridis RGB (uint8, shape (..., 3)) of heights over [lo, hi] (default: their finite range)."""
    h = np.asarray(heights_m, dtype=float)
    finite = h[np.isfinite(h)]
    lo = float(finite.min()) if lo is None and finite.size else (lo or 0.0)
    hi = float(finite.max()) if hi is None and finite.size else (hi or 1.0)
    return _colormap(h, _VIRIDIS, lo, hi)


def traversability_colors(score: Array) -> Array:
    """Red (0, not traversable) to green (1, free) RGB (uint8, shape (..., 3))."""
    return _colormap(score, _TRAVERSABILITY, 0.0, 1.0)


def heightfield_mesh(heights_m: Array, resolution_m: float, origin_xy_m: Array) -> tuple[Array, Array]:
    """Triangle surface of a grid: ``heights_m[i, j]`` at (x0 + j res, y0 + i res), rows along y.

    Non-finite heights are drawn at the lowest finite height. Returns vertices (R*C, 3), faces.
    """
    h = np.asarray(heights_m, dtype=float)
    rows, cols = h.shape
    finite = h[np.isfinite(h)]
    h = np.where(np.isfinite(h), h, finite.min() if finite.size else 0.0)
    ys, xs = np.meshgrid(np.arange(rows) * resolution_m, np.arange(cols) * resolution_m, indexing="ij")
    vertices = np.column_stack([xs.ravel() + origin_xy_m[0], ys.ravel() + origin_xy_m[1], h.ravel()])
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])  # counter-clockwise from above
    return vertices, faces
