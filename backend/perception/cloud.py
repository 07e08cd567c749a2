"""Point-cloud cleaning: units, non-finite points, noise, outliers, levelling, recentring, crop.

``load_cloud(path)`` / ``load_cloud_bytes(data, filename)`` read a file (see
:mod:`backend.perception.readers`) and return a :class:`Cloud` in the *terrain
frame*: metres, z up, the xy bounds centred on the origin, the ground near
z = 0. The transform from file coordinates is kept, so poses given in the
file's frame can be mapped (``Cloud.to_terrain``).

Outliers (:func:`statistical_outliers`, in the spirit of PCL's
StatisticalOutlierRemoval): a point whose mean distance to its ``outlier_k``
nearest neighbours is more than ``outlier_ratio`` times the median of its
neighbours' own mean distances is dropped. The test is relative to the
cloud's own local spacing, so a sparse airborne tile and the far field of a
ground scan are kept, and no cloud is ever all outliers.

Levelling (:func:`levelling`) only when the data are evidently in a tilted
sensor frame: no CRS in the file, and a dominant plane (RANSAC, then least
squares: the plane ``n . p = d`` with the most inliers within
``ransac_threshold_m`` among one point per 5 cm voxel, so a plane wins by its
area; only planes within ``level_max_tilt_deg`` of horizontal compete, so a
wall never becomes the floor) that carries at least ``level_min_support`` of
the area and is tilted more than ``level_min_tilt_deg``. The cloud is then
rotated by the smallest rotation taking n to +z (Rodrigues, axis n x z).
Georeferenced data (a CRS) keep their z. Either way the ground plane's height
at the centre becomes z = 0, and ``Cloud.notes`` say what was done and why.
"""

from __future__ import annotations

import dataclasses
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
REFIT_MAX_POINTS = 1_000_000  # the least-squares refits of a larger cloud use a seeded sample of this size


@dataclass(frozen=True, kw_only=True)
class CloudConfig:
    """How a cloud is cleaned. ``crop_xy_m`` = (x_min, x_max, y_min, y_max) in the terrain frame, or None."""

    scale: float = tunable(1.0, 1e-4, 1e4, 0.001, "")  # user scale on top of the file's units
    max_extent_m: float = tunable(100_000.0, 1.0, 1_000_000.0, 1.0, "m")  # beyond: wrong units
    outlier_k: float = tunable(8, 2, 64, 1, "points")
    outlier_ratio: float = tunable(3.0, 1.5, 20.0, 0.1, "")
    ransac_threshold_m: float = tunable(0.03, 0.002, 0.5, 0.001, "m")
    ransac_iterations: float = tunable(200, 10, 5000, 10, "")
    level_min_tilt_deg: float = tunable(5.0, 0.0, 45.0, 0.5, "deg")
    level_max_tilt_deg: float = tunable(45.0, 5.0, 89.0, 1.0, "deg")
    level_min_support: float = tunable(0.2, 0.0, 1.0, 0.01, "")  # of the area sample within the band
    level: bool = True  # level an evidently tilted cloud (False: keep the file's orientation)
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
    levelled: bool = False
    crs: str | None = None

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
    return load_cloud_bytes(read_file(path), str(path), config)


def read_file(path: str | Path) -> bytes:
    """A cloud file's bytes, its size checked first; TerrainError naming the file when it cannot be read."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as err:
        raise TerrainError(f"{path}: cannot read ({err.strerror or err})") from None
    if size > MAX_FILE_BYTES:
        raise TerrainError(f"{path}: {size:,} bytes is over the {MAX_FILE_BYTES:,} byte limit")
    try:
        return path.read_bytes()
    except OSError as err:
        raise TerrainError(f"{path}: cannot read ({err.strerror or err})") from None


def load_cloud_bytes(data: bytes, filename: str, config: CloudConfig | None = None) -> Cloud:
    """As :func:`load_cloud`, from the bytes of an upload; ``filename``'s suffix picks the reader."""
    config = config or CloudConfig()
    raw = read_points(bytes(data), filename, max_points=config.max_points)
    return clean_cloud(raw, filename, config)


def clean_cloud(raw: RawPoints, source: str, config: CloudConfig) -> Cloud:
    """:func:`prepare_cloud`, then the crop, then the statistical outlier test on what is left."""
    cloud = prepare_cloud(raw, source, config)
    xyz, dropped = cloud.points_m, dict(cloud.dropped)
    if config.crop_xy_m is not None:
        inside = in_box(xyz, config.crop_xy_m)
        dropped["cropped"] = int(len(xyz) - inside.sum())
        xyz = xyz[inside]
        if len(xyz) == 0:
            raise TerrainError(f"{source}: the crop {config.crop_xy_m} leaves no points")
    if config.drop_outliers:
        keep = statistical_outliers(xyz, int(config.outlier_k), config.outlier_ratio)
        dropped["outliers"] = int(len(xyz) - keep.sum())
        xyz = xyz if keep.all() else xyz[keep]
    return dataclasses.replace(cloud, points_m=xyz, dropped=dropped)


def prepare_cloud(raw: RawPoints, source: str, config: CloudConfig) -> Cloud:
    """Scale, drop non-finite / noise / far-stray points, check the extent, level if evident, recentre."""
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
    if len(xyz) == 0:
        raise TerrainError(f"{source}: no points left after dropping noise classes")
    unit_scale, notes = raw.unit_scale_m * config.scale, [f"units: {raw.units}"]
    if raw.geographic:
        degrees_m, note = geographic_scale_m(xyz, raw.offset_m)
        notes.append(note)
        xyz, unit_scale = xyz * degrees_m, unit_scale * degrees_m
    xyz = xyz * config.scale if config.scale != 1.0 else xyz.copy()  # a fresh array: shifted in place below
    robust_lo, robust_hi = robust_bounds(xyz)
    _check_extent(robust_hi - robust_lo, source, config)  # stray points cannot trip this one
    near = in_box(xyz, robust_lo - config.max_extent_m, robust_hi + config.max_extent_m)
    dropped["far_strays"] = int(len(xyz) - near.sum())
    xyz = xyz if near.all() else xyz[near]
    xyz, normal, R, shift, level_note = _level_and_centre(xyz, raw.crs, config)
    notes.append(level_note)
    return Cloud(
        points_m=xyz,
        source=source,
        units=raw.units,
        n_read=n_read,
        dropped=dropped,
        offset_m=raw.offset_m * (unit_scale / np.where(raw.unit_scale_m > 0, raw.unit_scale_m, 1.0)),
        R_level=R,
        shift_m=shift,
        ground_normal_raw=normal,
        unit_scale=unit_scale,
        notes=tuple(notes),
        levelled=not np.allclose(R, np.eye(3)),
        crs=raw.crs,
    )


EARTH_M_PER_DEGREE_LAT = 110_574.0
EARTH_M_PER_DEGREE_LON_EQUATOR = 111_320.0


def geographic_scale_m(xyz: Array, offset: Array) -> tuple[Array, str]:
    """Metres per degree (3,) for x = longitude, y = latitude about the cloud's centre (equirectangular),
    with a note; coordinates that are no plausible angles (|lon| > 180 or |lat| > 90) stay as read."""
    lon = (column_min(xyz[:, :1])[0] + offset[0], column_max(xyz[:, :1])[0] + offset[0])
    lat = (column_min(xyz[:, 1:2])[0] + offset[1], column_max(xyz[:, 1:2])[0] + offset[1])
    if max(abs(lon[0]), abs(lon[1])) > 180.0 or max(abs(lat[0]), abs(lat[1])) > 90.0:
        return np.ones(3), (
            f"the file declares longitude/latitude in degrees, but its coordinates (x {lon[0]:.4g}..{lon[1]:.4g}, "
            f"y {lat[0]:.4g}..{lat[1]:.4g}) are no plausible angles: read as metres"
        )
    lat0 = np.radians(0.5 * (lat[0] + lat[1]))
    scale = np.array([EARTH_M_PER_DEGREE_LON_EQUATOR * np.cos(lat0), EARTH_M_PER_DEGREE_LAT, 1.0])
    return scale, f"longitude/latitude in degrees turned into metres about latitude {np.degrees(lat0):.4f} deg"


def in_box(xyz: Array, lo, hi=None) -> Array:
    """(n,) bool: inside an xy box ``(x0, x1, y0, y1)`` (one argument) or inside the 3-D box [lo, hi]."""
    if hi is None:
        x0, x1, y0, y1 = lo
        return (xyz[:, 0] >= x0) & (xyz[:, 0] <= x1) & (xyz[:, 1] >= y0) & (xyz[:, 1] <= y1)
    inside = np.ones(len(xyz), dtype=bool)
    for k in range(3):
        inside &= (xyz[:, k] >= lo[k]) & (xyz[:, k] <= hi[k])
    return inside


def _check_extent(extent: Array, source: str, config: CloudConfig) -> None:
    if extent.max() > config.max_extent_m:
        raise TerrainError(
            f"{source}: absurd extent {extent[0]:.3g} x {extent[1]:.3g} x {extent[2]:.3g} m "
            f"(limit {config.max_extent_m:g} m per axis; wrong units? use a scale or crop)"
        )


SOR_MAX_POINTS = 2_000_000  # beyond, the test runs on a seeded sample and the rest is thinned away


def statistical_outliers(xyz: Array, k: int = 8, ratio: float = 3.0) -> Array:
    """(n,) bool, True for inliers (scipy's cKDTree): d_i, the mean distance to the k nearest neighbours, is at
    most ``ratio`` times the local spacing, the smaller of the median d_j over those neighbours and the median
    d over the points in the same xy cell (``OUTLIER_CELL_SPACINGS`` median spacings wide, at least
    ``OUTLIER_CELL_M``). The neighbours catch a lone point; the cell catches a sparse swarm over dense ground
    (dust, birds), whose members are each other's neighbours. Clouds of at most k points are all inliers.
    Above ``SOR_MAX_POINTS`` only a seeded sample of that size is tested; the other points are thinned away."""
    n = len(xyz)
    if n <= k:
        return np.ones(n, dtype=bool)
    from scipy.spatial import cKDTree

    if n > SOR_MAX_POINTS:
        sample = np.sort(np.random.default_rng(0).choice(n, SOR_MAX_POINTS, replace=False))
        keep = np.zeros(n, dtype=bool)
        keep[sample] = statistical_outliers(xyz[sample], k, ratio)
        return keep
    tree = cKDTree(xyz)
    distance, index = tree.query(xyz, k=k + 1, workers=-1)
    mean_d = distance[:, 1:].mean(axis=1)
    neighbours = np.median(mean_d[index[:, 1:]], axis=1)
    cell_m = max(OUTLIER_CELL_M, OUTLIER_CELL_SPACINGS * float(np.median(mean_d)))
    ij = np.floor((xyz[:, :2] - column_min(xyz[:, :2])) / cell_m).astype(np.int64)
    cell = ij[:, 1] * (int(ij[:, 0].max()) + 1) + ij[:, 0]
    order = np.lexsort((mean_d, cell))
    sorted_cell = cell[order]
    starts = np.flatnonzero(np.r_[True, sorted_cell[1:] != sorted_cell[:-1]])
    sizes = np.diff(np.r_[starts, n])
    medians = mean_d[order][starts + (sizes - 1) // 2]
    in_cell = np.empty(n)
    in_cell[order] = np.repeat(medians, sizes)
    local = np.minimum(neighbours, in_cell)
    return mean_d <= ratio * np.maximum(local, 1e-9)


OUTLIER_CELL_M = 0.5
OUTLIER_CELL_SPACINGS = 20.0


def _level_and_centre(xyz: Array, crs: str | None, config: CloudConfig) -> tuple[Array, Array, Array, Array, str]:
    """Level an evidently tilted cloud, centre the xy bounds, put the ground at z = 0 under the centre:
    (points, raw ground normal, R, shift, a note saying what was done and why)."""
    R, shift = np.eye(3), np.zeros(3)
    if len(xyz) < 3:
        return xyz, np.array([0.0, 0.0, 1.0]), R, shift, "too few points to find a ground plane"
    rng = rng_for(config)
    normal, d, support = ground_plane(
        xyz, config.ransac_threshold_m, int(config.ransac_iterations), rng, max_tilt_deg=config.level_max_tilt_deg
    )
    level, note = levelling(normal, support, crs, config)
    if level:
        R = rotation_to_z(normal)
        xyz = rotate(xyz, R)
    if config.recentre:
        shift[:2] = -(column_min(xyz[:, :2]) + column_max(xyz[:, :2])) / 2.0
    if level:
        shift[2] = -d  # the plane n.p = d lands on z = d after the rotation
    else:  # the plane's height under the centre of the xy bounds
        centre = -shift[:2] if config.recentre else 0.5 * (column_min(xyz[:, :2]) + column_max(xyz[:, :2]))
        shift[2] = -(d - normal[0] * centre[0] - normal[1] * centre[1]) / max(normal[2], 1e-6)
    xyz += shift
    return xyz, normal, R, shift, note


def levelling(normal: Array, support: float, crs: str | None, config: CloudConfig) -> tuple[bool, str]:
    """Whether to level a cloud whose dominant plane has ``normal`` and carries ``support`` of the area, and why."""
    tilt = float(np.degrees(np.arccos(np.clip(normal[2], -1.0, 1.0))))
    if not config.level:
        return False, "levelling off"
    if crs is not None:
        return False, f"not levelled: the file is georeferenced ({crs}), its z is up (ground plane {tilt:.1f} deg)"
    if support < config.level_min_support:
        return False, f"not levelled: no dominant ground plane (the best holds {support:.0%} of the area)"
    if tilt <= config.level_min_tilt_deg:
        return False, f"not levelled: the ground plane is {tilt:.1f} deg from horizontal"
    return True, f"levelled: no CRS and a dominant plane ({support:.0%} of the area) tilted {tilt:.1f} deg"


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


def voxel_representatives(xyz: Array, voxel_m: float) -> Array:
    """One point per occupied voxel of edge ``voxel_m`` (k, 3): a sample whose density follows area, not range."""
    ijk = np.floor((xyz - column_min(xyz)) / voxel_m).astype(np.int64)
    dims = column_max(ijk) + 1
    keys = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    _, first = np.unique(keys, return_index=True)
    return xyz[first]


def ground_plane(
    xyz: Array, threshold_m: float, iterations: int, rng: np.random.Generator, *, max_tilt_deg: float = 90.0
) -> tuple[Array, float, float]:
    """Dominant plane ``n . p = d`` (n unit, n_z > 0) of a cloud among planes within ``max_tilt_deg`` of
    horizontal: RANSAC on an area sample, least-squares refits. Returns (n, d, the fraction of the area
    sample within ``threshold_m`` of it)."""
    sample = xyz if len(xyz) <= 4 * RANSAC_SAMPLE else xyz[rng.choice(len(xyz), 4 * RANSAC_SAMPLE, replace=False)]
    sample = voxel_representatives(sample, RANSAC_VOXEL_M)
    if len(sample) > RANSAC_SAMPLE:
        sample = sample[rng.choice(len(sample), RANSAC_SAMPLE, replace=False)]
    best_count, best = -1, (np.array([0.0, 0.0, 1.0]), float(np.median(sample[:, 2])))
    triples = rng.integers(0, len(sample), size=(iterations, 3))
    a, b, c = sample[triples[:, 0]], sample[triples[:, 1]], sample[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    min_nz = np.cos(np.radians(max_tilt_deg)) - 1e-12
    for k in np.flatnonzero(norms > 1e-9):
        n = normals[k] / norms[k]
        if abs(n[2]) < min_nz:
            continue
        count = int(np.count_nonzero(np.abs(sample @ n - n @ a[k]) < threshold_m))
        if count > best_count:
            best_count, best = count, (n, float(n @ a[k]))
    n, d = best
    fit = xyz if len(xyz) <= REFIT_MAX_POINTS else xyz[rng.integers(0, len(xyz), REFIT_MAX_POINTS)]
    for band_m in (threshold_m, threshold_m / 2.0, threshold_m / 3.0):  # refits on tightening bands
        inliers = np.abs(fit @ n - d) < band_m
        if inliers.sum() < 3:
            break
        pts = fit[inliers]
        centroid = np.array([pts[:, k].mean() for k in range(3)])
        centred = pts - centroid
        _, vectors = np.linalg.eigh(centred.T @ centred)  # the normal: the smallest principal axis
        normal = vectors[:, 0]
        n = normal if normal @ n >= 0.0 else -normal
        d = float(n @ centroid)
    if n[2] < 0.0:
        n, d = -n, -d
    support = float(np.count_nonzero(np.abs(sample @ n - d) < threshold_m)) / max(len(sample), 1)
    return n, d, support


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
