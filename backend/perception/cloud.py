"""Point-cloud cleaning: units, non-finite points, noise, outliers, levelling, recentring, crop.

``load_cloud(path)`` / ``load_cloud_bytes(data, filename)`` read a file (see
:mod:`backend.perception.readers`) and return a :class:`Cloud` in the *terrain
frame*: metres, the dominant ground plane levelled to z = 0, the xy bounds
centred on the origin. The transform from file coordinates is kept, so poses
given in the file's frame can be mapped (``Cloud.to_terrain``).

Levelling (RANSAC then least squares): the plane ``n . p = d`` with the most
inliers within ``ransac_threshold_m`` among one point per 5 cm voxel (so a
plane wins by its area, not by how densely a nearby scanner sampled it) is
refined by principal axes of its inliers in the whole cloud, on tightening bands; the
cloud is rotated by the smallest rotation taking n to +z (Rodrigues, axis
n x z) and shifted so that the plane is z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from backend.params import tunable, validate
from backend.perception.readers import (
    MAX_FILE_BYTES,
    MAX_POINTS,
    RawPoints,
    TerrainError,
    column_max,
    column_min,
    read_points,
)

Array = np.ndarray

RANSAC_VOXEL_M = 0.05
RANSAC_SAMPLE = 20_000


@dataclass(frozen=True, kw_only=True)
class CloudConfig:
    """How a cloud is cleaned. ``crop_xy_m`` = (x_min, x_max, y_min, y_max) in the terrain frame, or None."""

    scale: float = tunable(1.0, 1e-4, 1e4, 0.001, "")  # user scale on top of the file's units
    max_extent_m: float = tunable(500.0, 1.0, 10_000.0, 1.0, "m")
    outlier_voxel_m: float = tunable(0.10, 0.01, 1.0, 0.01, "m")
    outlier_min_neighbours: float = tunable(4, 0, 100, 1, "points")  # in the 3x3x3 voxels around a point
    ransac_threshold_m: float = tunable(0.03, 0.002, 0.5, 0.001, "m")
    ransac_iterations: float = tunable(200, 10, 5000, 10, "")
    level: bool = True  # rotate the dominant ground plane to z = 0 (False: keep the file's orientation and z)
    recentre: bool = True
    drop_noise_classes: bool = True
    drop_outliers: bool = True
    crop_xy_m: tuple[float, float, float, float] | None = None
    max_points: int = MAX_POINTS
    seed: int = 0

    def __post_init__(self) -> None:
        validate(self)
        if self.crop_xy_m is not None:
            x0, x1, y0, y1 = self.crop_xy_m
            if not (x0 < x1 and y0 < y1):
                raise ValueError(f"crop_xy_m must be (x_min, x_max, y_min, y_max) with min < max, got {self.crop_xy_m}")
        if self.max_points < 1:
            raise ValueError("max_points must be >= 1")


@dataclass(frozen=True)
class Cloud:
    """A cleaned cloud in the terrain frame.

    ``points_m`` (n, 3) float64. A file point p_f (file units) maps to the
    terrain frame as ``R_level @ (p_f * unit_scale - offset_m) + shift_m``
    (``unit_scale`` (3,) [m per file unit], user scale included).
    ``dropped`` counts points removed per reason.
    """

    points_m: Array
    source: str
    units: str
    n_read: int
    dropped: dict[str, int]
    offset_m: Array
    R_level: Array
    shift_m: Array
    ground_normal_raw: Array
    unit_scale: Array = field(default_factory=lambda: np.ones(3))
    notes: tuple[str, ...] = field(default_factory=tuple)

    def to_terrain(self, p_file: Array) -> Array:
        """File-frame points (..., 3) [file units] into the terrain frame [m]."""
        p = np.asarray(p_file, dtype=np.float64) * self.unit_scale - self.offset_m
        return p @ self.R_level.T + self.shift_m  # (few points: plain matmul)

    @property
    def bounds_m(self) -> Array:
        """(2, 3): min and max corner [m]."""
        return np.stack([column_min(self.points_m), column_max(self.points_m)])


def load_cloud(path: str | Path, config: CloudConfig | None = None) -> Cloud:
    """Read and clean a point-cloud file; TerrainError naming the file and the problem."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as err:
        raise TerrainError(f"{path}: cannot read ({err.strerror or err})") from None
    if size > MAX_FILE_BYTES:
        raise TerrainError(f"{path}: {size:,} bytes is over the {MAX_FILE_BYTES:,} byte limit")
    try:
        data = path.read_bytes()
    except OSError as err:
        raise TerrainError(f"{path}: cannot read ({err.strerror or err})") from None
    return load_cloud_bytes(data, str(path), config)


def load_cloud_bytes(data: bytes, filename: str, config: CloudConfig | None = None) -> Cloud:
    """As :func:`load_cloud`, from the bytes of an upload; ``filename``'s suffix picks the reader."""
    config = config or CloudConfig()
    raw = read_points(bytes(data), filename, max_points=config.max_points)
    return clean_cloud(raw, filename, config)


def clean_cloud(raw: RawPoints, source: str, config: CloudConfig) -> Cloud:
    """Scale, drop non-finite / noise / outlier points, check the extent, level, recentre, crop."""
    xyz = raw.xyz
    n_read = len(xyz)
    dropped: dict[str, int] = {}
    keep = finite_rows(xyz)
    dropped["non_finite"] = int(n_read - keep.sum())
    if not keep.any():
        raise TerrainError(f"{source}: no finite points ({n_read:,} read, all NaN or infinite)")
    if config.drop_noise_classes and raw.noise is not None:
        dropped["noise_class"] = int((raw.noise & keep).sum())
        keep &= ~raw.noise
    xyz = xyz if keep.all() else xyz[keep]
    xyz = xyz * config.scale if config.scale != 1.0 else xyz.copy()  # a fresh array: shifted in place below
    if len(xyz) == 0:
        raise TerrainError(f"{source}: no points left after dropping noise classes")
    robust_lo, robust_hi = robust_bounds(xyz)
    _check_extent(robust_hi - robust_lo, source, config)  # stray points cannot trip this one
    if config.drop_outliers:
        xyz = _drop_outliers(xyz, robust_lo, robust_hi, config, source, dropped)
    _check_extent(column_max(xyz) - column_min(xyz), source, config)
    xyz, normal, R, shift = _level_and_centre(xyz, config)
    if config.crop_xy_m is not None:
        x0, x1, y0, y1 = config.crop_xy_m
        inside = (xyz[:, 0] >= x0) & (xyz[:, 0] <= x1) & (xyz[:, 1] >= y0) & (xyz[:, 1] <= y1)
        dropped["cropped"] = int(len(xyz) - inside.sum())
        xyz = xyz[inside]
        if len(xyz) == 0:
            raise TerrainError(f"{source}: the crop {config.crop_xy_m} leaves no points")
    return Cloud(
        points_m=xyz,
        source=source,
        units=raw.units,
        n_read=n_read,
        dropped=dropped,
        offset_m=raw.offset_m * config.scale,
        R_level=R,
        shift_m=shift,
        ground_normal_raw=normal,
        unit_scale=raw.unit_scale_m * config.scale,
        notes=(f"units: {raw.units}",),
    )


def _check_extent(extent: Array, source: str, config: CloudConfig) -> None:
    if extent.max() > config.max_extent_m:
        raise TerrainError(
            f"{source}: absurd extent {extent[0]:.3g} x {extent[1]:.3g} x {extent[2]:.3g} m "
            f"(limit {config.max_extent_m:g} m per axis; wrong units? use a scale or crop)"
        )


def _drop_outliers(
    xyz: Array, robust_lo: Array, robust_hi: Array, config: CloudConfig, source: str, dropped: dict[str, int]
) -> Array:
    """Points far outside the robust box are outliers outright (they would also overflow the voxel keys)."""
    lo, hi = robust_lo - config.max_extent_m, robust_hi + config.max_extent_m
    near = np.ones(len(xyz), dtype=bool)
    for k in range(3):
        near &= (xyz[:, k] >= lo[k]) & (xyz[:, k] <= hi[k])
    inliers = near.copy()
    inliers[near] = isolated_mask(xyz[near], config.outlier_voxel_m, int(config.outlier_min_neighbours))
    dropped["outliers"] = int(len(xyz) - inliers.sum())
    if not inliers.any():
        raise TerrainError(f"{source}: every point is an isolated outlier")
    return xyz if inliers.all() else xyz[inliers]


def _level_and_centre(xyz: Array, config: CloudConfig) -> tuple[Array, Array, Array, Array]:
    """Rotate the ground plane to z = 0 and centre the xy bounds: (points, raw normal, R, shift)."""
    normal, R, shift = np.array([0.0, 0.0, 1.0]), np.eye(3), np.zeros(3)
    if config.level and len(xyz) >= 3:
        normal, d = ground_plane(xyz, config.ransac_threshold_m, int(config.ransac_iterations), rng_for(config))
        R = rotation_to_z(normal)
        xyz = rotate(xyz, R)
        shift[2] = -d  # the plane n.p = d lands on z = d after the rotation
    if config.recentre:
        shift[:2] = -(column_min(xyz[:, :2]) + column_max(xyz[:, :2])) / 2.0
    xyz += shift
    return xyz, normal, R, shift


def rng_for(config: CloudConfig) -> np.random.Generator:
    """The seeded generator of the RANSAC sampling: the same file always levels the same way."""
    return np.random.default_rng(config.seed)


def rotate(points: Array, R: Array) -> Array:
    """``points @ R.T`` for (n, 3) points, column by column (numpy's matmul with a 3x3 is several times slower)."""
    out = np.empty_like(points)
    for k in range(3):
        out[:, k] = points[:, 0] * R[k, 0] + points[:, 1] * R[k, 1] + points[:, 2] * R[k, 2]
    return out


def finite_rows(xyz: Array) -> Array:
    """(n,) bool: all coordinates finite (per column: ``isfinite(..).all(axis=1)`` is ~10x slower)."""
    return np.isfinite(xyz[:, 0]) & np.isfinite(xyz[:, 1]) & np.isfinite(xyz[:, 2])


def robust_bounds(xyz: Array, fraction: float = 0.001) -> tuple[Array, Array]:
    """Per-axis 0.1 % and 99.9 % quantiles (3,) each, from at most 200k points (seeded sample)."""
    sample = xyz if len(xyz) <= 200_000 else xyz[np.random.default_rng(0).choice(len(xyz), 200_000, replace=False)]
    q = np.array([np.quantile(sample[:, k], [fraction, 1.0 - fraction]) for k in range(3)])
    return q[:, 0], q[:, 1]


def isolated_mask(xyz: Array, voxel_m: float, min_neighbours: int) -> Array:
    """True for points with at least ``min_neighbours`` other points in their 3x3x3 voxel block.

    Points on a voxel grid of edge ``voxel_m``; the count per voxel comes from
    the unique voxel keys, the block count from 27 sorted look-ups. (n,) bool.
    """
    if min_neighbours <= 0 or len(xyz) == 0:
        return np.ones(len(xyz), dtype=bool)
    ijk = np.floor((xyz - column_min(xyz)) / voxel_m).astype(np.int64) + 1
    dims = column_max(ijk) + 2
    keys = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    uniq, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    block = np.zeros(len(uniq), dtype=np.int64)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                probe = uniq + (dx * dims[1] + dy) * dims[2] + dz
                idx = np.searchsorted(uniq, probe)
                idx[idx == len(uniq)] = 0
                block += np.where(uniq[idx] == probe, counts[idx], 0)
    return (block - 1 >= min_neighbours)[inverse.ravel()]


def voxel_representatives(xyz: Array, voxel_m: float) -> Array:
    """One point per occupied voxel of edge ``voxel_m`` (k, 3): a sample whose density follows area, not range."""
    ijk = np.floor((xyz - column_min(xyz)) / voxel_m).astype(np.int64)
    dims = column_max(ijk) + 1
    keys = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    _, first = np.unique(keys, return_index=True)
    return xyz[first]


def ground_plane(xyz: Array, threshold_m: float, iterations: int, rng: np.random.Generator) -> tuple[Array, float]:
    """Dominant plane ``n . p = d`` (n unit, n_z > 0) of a cloud: RANSAC on a sample, least-squares refits."""
    sample = xyz if len(xyz) <= 4 * RANSAC_SAMPLE else xyz[rng.choice(len(xyz), 4 * RANSAC_SAMPLE, replace=False)]
    sample = voxel_representatives(sample, RANSAC_VOXEL_M)
    if len(sample) > RANSAC_SAMPLE:
        sample = sample[rng.choice(len(sample), RANSAC_SAMPLE, replace=False)]
    best_count, best = -1, (np.array([0.0, 0.0, 1.0]), float(np.median(sample[:, 2])))
    triples = rng.integers(0, len(sample), size=(iterations, 3))
    a, b, c = sample[triples[:, 0]], sample[triples[:, 1]], sample[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    for k in np.flatnonzero(norms > 1e-9):
        n = normals[k] / norms[k]
        count = int(np.count_nonzero(np.abs(sample @ n - n @ a[k]) < threshold_m))
        if count > best_count:
            best_count, best = count, (n, float(n @ a[k]))
    n, d = best
    for band_m in (threshold_m, threshold_m / 2.0, threshold_m / 3.0):  # refits on tightening bands
        inliers = np.abs(xyz @ n - d) < band_m
        if inliers.sum() < 3:
            break
        pts = xyz[inliers]
        centroid = np.array([pts[:, k].mean() for k in range(3)])
        centred = pts - centroid
        _, vectors = np.linalg.eigh(centred.T @ centred)  # the normal: the smallest principal axis
        normal = vectors[:, 0]
        n = normal if normal @ n >= 0.0 else -normal
        d = float(n @ centroid)
    if n[2] < 0.0:
        n, d = -n, -d
    return n, d


def rotation_to_z(n: Array) -> Array:
    """Smallest rotation R with R n = +z (Rodrigues about n x z); n unit with n_z > 0. (3, 3)."""
    n = np.asarray(n, dtype=np.float64) / np.linalg.norm(n)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(n, z)
    s, c = np.linalg.norm(axis), float(n @ z)
    if s < 1e-12:
        return np.eye(3)
    k = axis / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)
