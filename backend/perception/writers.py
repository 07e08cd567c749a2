"""Point-cloud writers for every format the readers take (sample terrains, tests, exports).

``cloud_bytes(points, filename, ...)`` returns the file's bytes, the format
chosen by the suffix; ``write_cloud`` writes them. LAS/LAZ store integer
coordinates: ``las_scale`` (default 1 mm) and an offset (the floor of the
minimum) are chosen so float64 coordinates survive to the scale; a LAS can
be written in feet (``las_unit``) with the matching GeoTIFF unit keys.
"""

from __future__ import annotations

import datetime
import io
from pathlib import Path

import numpy as np

from backend.perception.readers import (
    GEOKEY_PROJ_LINEAR_UNITS,
    GEOKEY_VERTICAL_UNITS,
    INTERNATIONAL_FOOT_M,
    US_SURVEY_FOOT_M,
    TerrainError,
)

Array = np.ndarray

LAS_UNIT_CODES = {
    "metre": (9001, 1.0),
    "foot": (9002, INTERNATIONAL_FOOT_M),
    "us-survey-foot": (9003, US_SURVEY_FOOT_M),
}


def cloud_bytes(
    points: Array,
    filename: str,
    *,
    pcd_encoding: str = "binary_compressed",
    ply_encoding: str = "binary",
    las_scale: float = 0.001,
    las_unit: str = "metre",
    classification: Array | None = None,
    intensity: Array | None = None,
    las_date: datetime.date | None = None,
) -> bytes:
    """The bytes of a point-cloud file of ``points`` (n, 3) [m]; the format from ``filename``'s suffix."""
    points = np.asarray(points, dtype=np.float64)
    suffix = Path(filename).suffix.lower()
    if suffix == ".ply":
        return _ply(points, ply_encoding)
    if suffix == ".pcd":
        return _pcd(points, pcd_encoding, intensity)
    if suffix in (".las", ".laz"):
        return _las(points, suffix == ".laz", las_scale, las_unit, classification, intensity, las_date)
    if suffix == ".npy":
        buf = io.BytesIO()
        np.save(buf, points, allow_pickle=False)
        return buf.getvalue()
    if suffix in (".xyz", ".txt", ".csv"):
        delimiter = "," if suffix == ".csv" else " "
        buf = io.StringIO()
        np.savetxt(buf, points, fmt="%.4f", delimiter=delimiter, header=delimiter.join("xyz"), comments="# ")
        return buf.getvalue().encode()
    raise TerrainError(f"{filename}: cannot write extension {suffix!r}")


def write_cloud(points: Array, path: str | Path, **options) -> Path:
    """Write ``points`` (n, 3) [m] to ``path`` (see :func:`cloud_bytes` for the options)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(cloud_bytes(points, path.name, **options))
    return path


def _ply(points: Array, encoding: str) -> bytes:
    import trimesh

    return trimesh.PointCloud(points.astype(np.float32)).export(file_type="ply", encoding=encoding)


def _pcd(points: Array, encoding: str, intensity: Array | None) -> bytes:
    from pypcd4 import Encoding, PointCloud

    xyz = points.astype(np.float32)
    if intensity is None:
        cloud = PointCloud.from_xyz_points(xyz)
    else:
        cloud = PointCloud.from_xyzi_points(np.column_stack([xyz, np.asarray(intensity, np.float32)]))
    buf = io.BytesIO()
    cloud.save(buf, encoding=Encoding(encoding))
    return buf.getvalue()


def _las(
    points: Array,
    compress: bool,
    scale_m: float,
    unit: str,
    classification: Array | None,
    intensity: Array | None,
    date: datetime.date | None,
) -> bytes:
    import laspy
    from laspy.vlrs.known import GeoKeyDirectoryVlr, GeoKeyEntryStruct

    code, metres_per_unit = LAS_UNIT_CODES[unit]
    coords = points / metres_per_unit
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.full(3, scale_m / metres_per_unit)
    header.offsets = np.floor(coords.min(axis=0))
    if date is not None:  # laspy stamps today's date by default: fixed, a generator writes the same bytes each time
        header.creation_date = date
    geo = GeoKeyDirectoryVlr()
    geo.geo_keys_header.key_directory_version = 1
    geo.geo_keys_header.key_revision = 1
    geo.geo_keys = [
        GeoKeyEntryStruct(id=1024, tiff_tag_location=0, count=1, value_offset=1),  # GTModelType: projected
        GeoKeyEntryStruct(id=GEOKEY_PROJ_LINEAR_UNITS, tiff_tag_location=0, count=1, value_offset=code),
        GeoKeyEntryStruct(id=GEOKEY_VERTICAL_UNITS, tiff_tag_location=0, count=1, value_offset=code),
    ]
    geo.geo_keys_header.number_of_keys = len(geo.geo_keys)
    header.vlrs.append(geo)
    las = laspy.LasData(header)
    las.x, las.y, las.z = coords[:, 0], coords[:, 1], coords[:, 2]
    if classification is not None:
        las.classification = np.asarray(classification, dtype=np.uint8)
    else:
        las.classification = np.full(len(points), 2, dtype=np.uint8)  # ASPRS 2: ground
    if intensity is not None:
        las.intensity = np.asarray(intensity, dtype=np.uint16)
    buf = io.BytesIO()
    las.write(buf, do_compress=compress)
    return buf.getvalue()
