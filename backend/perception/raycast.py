"""Pure-numpy ray casters: a heightfield, an axis-aligned box, a plane, and their union.

Each has the signature of :data:`backend.perception.lidar.RayCast`:
``cast(origins (n, 3), directions (n, 3) unit, max_range_m) -> distances (n,)``
[m] along each ray to the first hit, ``inf`` for none. The simulator's
``mj_multiRay`` on a ray-only mesh fits the same slot (its -1 for "no hit"
is accepted by the scanner).

Heightfield: the surface is the bilinear interpolation of the map's cell
centres (unknown cells are no surface: rays pass). A ray is clipped to the
map's xy box and to the slab between the lowest and highest height, marched
in steps of ``step_fraction`` of a cell, and the first crossing is refined
by bisection to ~1e-4 of a cell.
"""

from __future__ import annotations

import functools

import numpy as np

from backend.perception.elevation import ElevationMap

Array = np.ndarray

NO_SURFACE_M = -1e6
BISECTION_STEPS = 12
SAMPLES_PER_BLOCK = 64
FIRST_BLOCK = 4
RAY_CHUNK = 8192


def _slab(origins: Array, directions: Array, lo: Array, hi: Array) -> tuple[Array, Array]:
    """Entry and exit distances of rays through the box [lo, hi] (any number of axes); t0 > t1 means a miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / directions
        ta, tb = (lo - origins) * inv, (hi - origins) * inv
    t_near, t_far = np.fmin(ta, tb), np.fmax(ta, tb)
    # Axis-parallel rays: inside the slab -> (-inf, inf), outside -> empty.
    parallel = directions == 0.0
    inside = (origins >= lo) & (origins <= hi)
    t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), t_near)
    t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), t_far)
    return t_near.max(axis=1), t_far.min(axis=1)


def raycast_box(origins: Array, directions: Array, max_range_m: float, *, box_min: Array, box_max: Array) -> Array:
    """First hit of each ray on the faces of the box [box_min, box_max] (3,) each [m]; inf if none."""
    t0, t1 = _slab(np.asarray(origins, float), np.asarray(directions, float), np.asarray(box_min), np.asarray(box_max))
    hit = (t1 >= t0) & (t1 >= 0.0)
    t = np.where(t0 >= 0.0, t0, t1)  # from inside the box: the exit face
    return np.where(hit & (t <= max_range_m), t, np.inf)


def raycast_plane(origins: Array, directions: Array, max_range_m: float, *, z_m: float = 0.0) -> Array:
    """First hit of each ray on the horizontal plane z = z_m [m]; inf if none."""
    dz = np.asarray(directions, float)[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z_m - np.asarray(origins, float)[:, 2]) / dz
    return np.where(np.isfinite(t) & (t >= 0.0) & (t <= max_range_m), t, np.inf)


def union(*casters):
    """A caster returning the nearest hit of several."""

    def cast(origins: Array, directions: Array, max_range_m: float) -> Array:
        return functools.reduce(np.fmin, (c(origins, directions, max_range_m) for c in casters))

    return cast


def _surface(heights: Array, origin_xy: Array, res: float, x: Array, y: Array) -> Array:
    ny, nx = heights.shape
    u = (x - origin_xy[0]) / res - 0.5
    v = (y - origin_xy[1]) / res - 0.5
    j0 = np.clip(np.floor(u).astype(np.int64), 0, nx - 2)
    i0 = np.clip(np.floor(v).astype(np.int64), 0, ny - 2)
    fu, fv = np.clip(u - j0, 0.0, 1.0), np.clip(v - i0, 0.0, 1.0)
    flat = heights.ravel()
    k = i0 * nx + j0
    return (flat[k] * (1 - fu) + flat[k + 1] * fu) * (1 - fv) + (flat[k + nx] * (1 - fu) + flat[k + nx + 1] * fu) * fv


def raycast_heightfield(
    origins: Array, directions: Array, max_range_m: float, *, elevation: ElevationMap, step_fraction: float = 0.5
) -> Array:
    """First hit of each ray on the map's surface [m]; inf if none (see the module docstring)."""
    origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    heights = np.where(np.isfinite(elevation.heights), elevation.heights, NO_SURFACE_M)
    known = elevation.heights[np.isfinite(elevation.heights)]
    result = np.full(len(origins), np.inf)
    if known.size == 0 or len(origins) == 0:
        return result
    res = elevation.resolution_m
    xs, ys = elevation.cell_centres()
    lo = np.array([xs[0], ys[0], known.min() - 1e-6])
    hi = np.array([xs[-1], ys[-1], known.max() + 1e-6])
    t_in, t_out = _slab(origins, directions, lo, hi)
    t_in, t_out = np.maximum(t_in, 0.0), np.minimum(t_out, max_range_m)
    active = np.flatnonzero(t_out >= t_in)
    origin_xy = np.array(elevation.origin_xy_m)
    step = step_fraction * res

    def f(idx: Array, t: Array) -> Array:  # ray height above the surface
        p = origins[idx] + directions[idx] * t[:, None]
        return p[:, 2] - _surface(heights, origin_xy, res, p[:, 0], p[:, 1])

    t_prev = t_in[active]
    above = f(active, t_prev) > 0.0
    start_hit = ~above  # the ray starts under the surface: hit at entry
    result[active[start_hit]] = t_prev[start_hit]
    active, t_prev, t_end = active[above], t_prev[above], t_out[active[above]]
    # March blocks of steps of every active ray at once (few Python iterations), in ray chunks; the
    # blocks grow from FIRST_BLOCK to SAMPLES_PER_BLOCK, as most rays hit soon after entering the slab.
    block = FIRST_BLOCK
    while active.size:
        ks = np.arange(1, block + 1) * step
        block = min(2 * block, SAMPLES_PER_BLOCK)
        keep = np.zeros(active.size, dtype=bool)
        for lo_k in range(0, active.size, RAY_CHUNK):
            sl = slice(lo_k, lo_k + RAY_CHUNK)
            idx, t0, t1 = active[sl], t_prev[sl], t_end[sl]
            t = np.minimum(t0[:, None] + ks[None, :], t1[:, None])
            p = origins[idx, None, :] + directions[idx, None, :] * t[..., None]
            below = p[..., 2] - _surface(heights, origin_xy, res, p[..., 0], p[..., 1]) <= 0.0
            crossed = below.any(axis=1)
            first = np.argmax(below, axis=1)
            if crossed.any():
                rows = np.flatnonzero(crossed)
                b = t[rows, first[rows]]
                a = np.where(first[rows] > 0, t[rows, np.maximum(first[rows] - 1, 0)], t0[rows])
                hit_idx = idx[rows]
                for _ in range(BISECTION_STEPS):
                    mid = 0.5 * (a + b)
                    under = f(hit_idx, mid) <= 0.0
                    b = np.where(under, mid, b)
                    a = np.where(under, a, mid)
                result[hit_idx] = b
            keep[sl] = ~crossed & (t[:, -1] < t1)
            t_prev[sl] = t[:, -1]
        active, t_prev, t_end = active[keep], t_prev[keep], t_end[keep]
    return result


def heightfield_caster(elevation: ElevationMap, step_fraction: float = 0.5):
    """``raycast_heightfield`` bound to a map, as a RayCast callback."""
    return functools.partial(raycast_heightfield, elevation=elevation, step_fraction=step_fraction)
