"""MuJoCo-ready terrain data from an elevation map (pure numpy: no MuJoCo import).

Heightfield (contact): MuJoCo's hfield spans ``[-size_x, size_x] x [-size_y,
size_y]`` around its geom's position with ``nrow x ncol`` samples at the grid
*vertices*, rows along y and row 0 at -y, elevation ``data * size_z`` above
the geom and a base ``size_base`` below it. Our cell centres become the
vertices, so ``size_x = (nx - 1) * res / 2``, the geom sits at the centre of
the cell centres with z = the lowest height, and ``data = (h - h_min) / (h_max
- h_min)`` in [0, 1] (MuJoCo does not normalise data written at run time).

Unknown cells need a height for contact. :class:`UnknownFill`:

- ``LOWEST`` (default): the lowest known height of the map. An unseen gap
  becomes a pit as deep as the lowest ground seen, so the robot never finds
  support that was never observed.
- ``NEAREST``: the nearest known height (optimistic: bridges gaps).
- ``VALUE``: a given height ``unknown_height_m``.

Ray-only mesh (simulated LIDAR): one vertex per cell centre, two triangles per
cell quad; with ``drop_unknown`` quads touching an unknown cell are left out
(so beams pass through, as through a real gap), otherwise unknown vertices get
the same fill as the heightfield.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from backend.perception.elevation import ElevationMap

Array = np.ndarray

MIN_ELEVATION_RANGE_M = 1e-3  # MuJoCo needs size_z > 0; a flat map gets a 1 mm range
DEFAULT_BASE_M = 0.2


class UnknownFill(enum.Enum):
    LOWEST = "lowest"
    NEAREST = "nearest"
    VALUE = "value"


@dataclass(frozen=True)
class HeightfieldData:
    """What an ``mjsHField`` + geom need.

    ``data`` (nrow, ncol) float32 in [0, 1], rows along y, row 0 at -y;
    ``size`` (x half-extent, y half-extent, z top, z base) [m];
    ``pos_m`` (3,) geom position: centre of the vertices in x, y and the lowest height in z.
    """

    data: Array
    size: tuple[float, float, float, float]
    pos_m: tuple[float, float, float]

    @property
    def nrow(self) -> int:
        return int(self.data.shape[0])

    @property
    def ncol(self) -> int:
        return int(self.data.shape[1])

    def height_at_vertices(self) -> Array:
        """World heights the hfield represents at its vertices (nrow, ncol) [m]."""
        return self.pos_m[2] + self.data.astype(np.float64) * self.size[2]


def filled_heights(
    elevation: ElevationMap, unknown: UnknownFill = UnknownFill.LOWEST, unknown_height_m: float = 0.0
) -> Array:
    """The map's heights (ny, nx) with every unknown cell filled as ``unknown`` says."""
    h = np.array(elevation.heights, dtype=np.float64)
    known = np.isfinite(h)
    if known.all():
        return h
    if not known.any():
        return np.full_like(h, unknown_height_m if unknown is UnknownFill.VALUE else 0.0)
    if unknown is UnknownFill.LOWEST:
        h[~known] = np.min(h[known])
    elif unknown is UnknownFill.NEAREST:
        _, (ii, jj) = ndimage.distance_transform_edt(~known, return_indices=True)
        h = h[ii, jj]
    else:
        h[~known] = unknown_height_m
    return h


def heightfield_data(
    elevation: ElevationMap,
    unknown: UnknownFill = UnknownFill.LOWEST,
    *,
    unknown_height_m: float = 0.0,
    base_m: float = DEFAULT_BASE_M,
) -> HeightfieldData:
    """Normalised MuJoCo heightfield of a map (see the module docstring for the conventions)."""
    h = filled_heights(elevation, unknown, unknown_height_m)
    ny, nx = h.shape
    lo, hi = float(h.min()), float(h.max())
    span = max(hi - lo, MIN_ELEVATION_RANGE_M)
    data = ((h - lo) / span).astype(np.float32)
    xs, ys = elevation.cell_centres()
    size = ((nx - 1) * elevation.resolution_m / 2.0, (ny - 1) * elevation.resolution_m / 2.0, span, float(base_m))
    pos = (float((xs[0] + xs[-1]) / 2.0), float((ys[0] + ys[-1]) / 2.0), lo)
    return HeightfieldData(data=data, size=size, pos_m=pos)


def terrain_mesh(
    elevation: ElevationMap,
    *,
    drop_unknown: bool = True,
    unknown: UnknownFill = UnknownFill.LOWEST,
    stride: int = 1,
) -> tuple[Array, Array]:
    """Triangle mesh of the map: vertices (n, 3) float64 [m] at cell centres, faces (m, 3) int32 (CCW seen from +z).

    ``stride`` > 1 keeps every stride-th cell (a coarser mesh). Quads touching
    unknown cells are dropped when ``drop_unknown``, else unknown heights are filled.
    """
    known = np.isfinite(elevation.heights)[::stride, ::stride]
    h = filled_heights(elevation, unknown)[::stride, ::stride]
    xs, ys = elevation.cell_centres()
    xs, ys = xs[::stride], ys[::stride]
    ny, nx = h.shape
    X, Y = np.meshgrid(xs, ys)
    vertices = np.column_stack([X.ravel(), Y.ravel(), h.ravel()])
    idx = np.arange(ny * nx).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]  # quad corners, CCW from +z
    quads_ok = np.ones((ny - 1, nx - 1), dtype=bool)
    if drop_unknown:
        quads_ok = known[:-1, :-1] & known[:-1, 1:] & known[1:, 1:] & known[1:, :-1]
    faces = np.concatenate(
        [np.stack([a, b, c], axis=-1)[quads_ok], np.stack([a, c, d], axis=-1)[quads_ok]], axis=0
    ).astype(np.int32)
    return vertices, faces
