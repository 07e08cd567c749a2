"""Point-cloud file readers: bytes + file name -> raw float64 points.

One reader per format, all behind :func:`read_points`. Every reader checks the
point count its header declares against a cap *before* allocating the points,
reads float64, and turns any failure of the underlying parser into a
:class:`TerrainError` naming the file and the problem. Readers never touch a
previous cloud or map: they only return new arrays.

| suffix | reader |
|---|---|
| ``.ply`` | trimesh (ascii / binary; vertices of a mesh or a point cloud) |
| ``.pcd`` | pypcd4 (ascii, binary, binary_compressed) |
| ``.las``, ``.laz`` | laspy (LAZ through lazrs); units from the CRS, noise classes flagged |
| ``.xyz``, ``.csv``, ``.txt``, ``.pts`` | our own text reader (comments, a header, any delimiter, extra columns) |
| ``.npy`` | numpy, ``allow_pickle=False``: (n, >=3) numbers or a structured array with x, y, z |
"""

from __future__ import annotations

import io
import re
import struct
from dataclasses import dataclass

import numpy as np

Array = np.ndarray

# A 10M-point benchmark must pass; clouds of tens of millions are refused before
# any point array is allocated (15M float64 xyz is 360 MB, the map pipeline ~3x that).
MAX_POINTS = 15_000_000
MAX_FILE_BYTES = 1_500_000_000

# Linear units by EPSG code (GeoTIFF ProjLinearUnitsGeoKey / VerticalUnitsGeoKey) [m per unit].
METRE = 1.0
INTERNATIONAL_FOOT_M = 0.3048
US_SURVEY_FOOT_M = 1200.0 / 3937.0
EPSG_LINEAR_UNITS_M = {9001: METRE, 9002: INTERNATIONAL_FOOT_M, 9003: US_SURVEY_FOOT_M, 9036: 1000.0}
GEOKEY_PROJ_LINEAR_UNITS = 3076
GEOKEY_GEOG_LINEAR_UNITS = 2052
GEOKEY_VERTICAL_UNITS = 4099
# ASPRS classes that are not terrain: 7 low point (noise), 18 high noise.
LAS_NOISE_CLASSES = (7, 18)

TEXT_SUFFIXES = (".xyz", ".csv", ".txt", ".pts")
SUFFIXES = (".ply", ".pcd", ".las", ".laz", ".npy", *TEXT_SUFFIXES)


def column_min(a: Array) -> Array:
    """Per-column minimum of (n, k): an axis-0 reduction over a strided view is ~10x slower."""
    return np.array([a[:, k].min() for k in range(a.shape[1])])


def column_max(a: Array) -> Array:
    """Per-column maximum of (n, k)."""
    return np.array([a[:, k].max() for k in range(a.shape[1])])


class TerrainError(ValueError):
    """A point cloud or terrain that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class RawPoints:
    """Points as read, before cleaning.

    ``xyz`` (n, 3) float64: file coordinates times ``unit_scale_m`` (3,)
    [m per file unit], so metres, minus ``offset_m`` (3,) [m]; ``noise`` (n,) bool marks points a file flags as
    noise (LAS classes 7 and 18), or None. ``units`` says where the unit came from.
    """

    xyz: Array
    offset_m: Array
    noise: Array | None
    units: str
    unit_scale_m: Array
    crs: str | None = None  # the coordinate reference system the file declares, or None
    geographic: bool = False  # the CRS says x, y are longitude, latitude in degrees


def read_points(data: bytes, filename: str, *, max_points: int = MAX_POINTS) -> RawPoints:
    """Parse ``data`` as the format its ``filename`` suffix names; TerrainError on anything unusable."""
    suffix = _suffix(filename)
    if suffix not in SUFFIXES:
        raise TerrainError(f"{filename}: unknown extension {suffix or '(none)'!r}; supported: {', '.join(SUFFIXES)}")
    if len(data) == 0:
        raise TerrainError(f"{filename}: empty file")
    if len(data) > MAX_FILE_BYTES:
        raise TerrainError(f"{filename}: {len(data):,} bytes is over the {MAX_FILE_BYTES:,} byte limit")
    reader = {".ply": _read_ply, ".pcd": _read_pcd, ".las": _read_las, ".laz": _read_las, ".npy": _read_npy}.get(
        suffix, _read_text
    )
    try:
        result = reader(data, filename, max_points)
        xyz, scale, noise, units = result[:4]
        crs, geographic = result[4:6] if len(result) > 4 else (None, False)
    except TerrainError:
        raise
    except MemoryError:
        raise TerrainError(f"{filename}: out of memory while reading") from None
    except Exception as err:  # third-party parsers raise anything on corrupt input
        raise TerrainError(f"{filename}: corrupt or truncated {suffix[1:].upper()} file ({err})") from err
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise TerrainError(f"{filename}: expected (n, 3) points, got shape {xyz.shape}")
    if len(xyz) == 0:
        raise TerrainError(f"{filename}: zero points")
    _check_count(len(xyz), max_points, filename)
    xyz = np.asarray(xyz, dtype=np.float64)
    finite = np.isfinite(xyz[:, 0]) & np.isfinite(xyz[:, 1]) & np.isfinite(xyz[:, 2])
    offset = np.floor(column_min(xyz[finite] if not finite.all() else xyz)) if finite.any() else np.zeros(3)
    scale3 = np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,)).copy()
    xyz = (xyz - offset) * scale3
    return RawPoints(
        xyz=xyz, offset_m=offset * scale3, noise=noise, units=units, unit_scale_m=scale3, crs=crs, geographic=geographic
    )


def _suffix(filename: str) -> str:
    name = str(filename).lower()
    dot = name.rfind(".")
    return name[dot:] if dot >= 0 and "/" not in name[dot:] else ""


def _check_count(n: int, max_points: int, filename: str) -> None:
    if n > max_points:
        raise TerrainError(f"{filename}: {n:,} points is over the cap of {max_points:,}; crop or thin the cloud")


def _xyz_from_structured(arr: Array, filename: str) -> Array:
    names = {name.lower(): name for name in arr.dtype.names or ()}
    if not {"x", "y", "z"} <= names.keys():
        raise TerrainError(f"{filename}: no x, y, z fields (fields: {', '.join(arr.dtype.names or ())})")
    return np.column_stack([np.asarray(arr[names[k]], dtype=np.float64) for k in ("x", "y", "z")])


# --- PLY (trimesh) ----------------------------------------------------------


_PLY_TYPE_BYTES = {
    "char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
    "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8,
}  # fmt: skip


def _ply_element_counts(header: list[str]) -> list[int]:
    counts = []
    for line in header:
        words = line.split()
        if len(words) >= 3 and words[0] == "element":
            counts.append(int(words[2]))
    return counts


def _read_ply(data: bytes, filename: str, max_points: int):
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise TerrainError(f"{filename}: not a PLY file (no 'ply ... end_header' header)")
    header = data[:end].decode("ascii", errors="replace").splitlines()
    n_vertex, vertex_bytes, only_vertices, binary = 0, 0, True, False
    element = None
    for line in header:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            binary = len(words) > 1 and words[1].startswith("binary")
        elif words[0] == "element" and len(words) >= 3:
            element = words[1]
            if element == "vertex":
                n_vertex = int(words[2])
            elif int(words[2]) > 0:
                only_vertices = False
        elif words[0] == "property" and element == "vertex":
            vertex_bytes += _PLY_TYPE_BYTES.get(words[1], 0) if words[1] != "list" else 0
    _check_count(n_vertex, max_points, filename)
    if n_vertex == 0:
        raise TerrainError(f"{filename}: zero points (PLY header declares no vertices)")
    body = len(data) - data.find(b"\n", end) - 1
    declared = sum(_ply_element_counts(header))  # each element takes at least one byte, ascii or binary
    if declared > body:
        raise TerrainError(
            f"{filename}: truncated PLY: header declares {declared:,} elements, file holds {body:,} bytes"
        )
    if binary and only_vertices and body < n_vertex * vertex_bytes:
        raise TerrainError(
            f"{filename}: truncated PLY: header declares {n_vertex:,} vertices "
            f"({n_vertex * vertex_bytes:,} bytes), file holds {body:,}"
        )
    import trimesh  # after the header checks: a refusal costs no import

    geometry = trimesh.load(io.BytesIO(data), file_type="ply", process=False)
    vertices = np.asarray(getattr(geometry, "vertices", np.empty((0, 3))), dtype=np.float64)
    if len(vertices) != n_vertex:
        raise TerrainError(f"{filename}: truncated PLY: header declares {n_vertex:,} vertices, read {len(vertices):,}")
    return vertices, 1.0, None, "metres (PLY has no units)"


# --- PCD (pypcd4) -------------------------------------------------------------


_PCD_MAX_VALUES = 4096  # numbers per point (sum of COUNT): real clouds carry up to a few hundred


def _read_pcd(data: bytes, filename: str, max_points: int):
    from pypcd4 import PointCloud
    from pypcd4.pypcd4 import Encoding, MetaData

    lines, pos = [], 0
    while pos < len(data) and len(lines) < 64:
        nl = data.find(b"\n", pos)
        nl = len(data) if nl < 0 else nl
        line = data[pos:nl].decode("utf-8", errors="replace").strip()
        pos = nl + 1
        if line and not line.startswith("#"):
            lines.append(line)
            if line.upper().startswith("DATA"):
                break
    if not lines or not lines[-1].upper().startswith("DATA"):
        raise TerrainError(f"{filename}: not a PCD file (no header ending in a DATA line)")
    meta = MetaData.parse_header(lines)
    _check_count(meta.points, max_points, filename)
    if meta.points == 0:
        raise TerrainError(f"{filename}: zero points (PCD header POINTS 0)")
    body = len(data) - pos
    values = sum(meta.count)  # numbers per point
    if values > _PCD_MAX_VALUES or any(size not in (1, 2, 4, 8) for size in meta.size):
        raise TerrainError(f"{filename}: corrupt PCD header: COUNT {meta.count} SIZE {meta.size}")
    # an ascii value takes at least 2 bytes ("0 "); a binary point its item size; compressed data is checked below
    least = meta.points * (2 * values if meta.data == Encoding.ASCII else 0)
    if least > body:
        raise TerrainError(
            f"{filename}: truncated PCD: header declares {meta.points:,} points, file holds {body:,} bytes"
        )
    itemsize = meta.build_dtype().itemsize
    if meta.data == Encoding.BINARY and body < meta.points * itemsize:
        raise TerrainError(
            f"{filename}: truncated binary PCD: header declares {meta.points:,} points "
            f"({meta.points * itemsize:,} bytes), file holds {body:,}"
        )
    if meta.data in (Encoding.BINARY_COMPRESSED, Encoding.BINARYSCOMPRESSED):
        if body < 8:
            raise TerrainError(f"{filename}: truncated compressed PCD (no size words)")
        compressed, uncompressed = struct.unpack("II", data[pos : pos + 8])
        if body - 8 < compressed:
            raise TerrainError(
                f"{filename}: truncated compressed PCD: {compressed:,} compressed bytes declared, {body - 8:,} present"
            )
        if uncompressed != meta.points * itemsize:
            raise TerrainError(f"{filename}: corrupt compressed PCD: size words disagree with the header")
    cloud = PointCloud.from_fileobj(io.BytesIO(data))
    if len(cloud.pc_data) != meta.points:
        raise TerrainError(
            f"{filename}: truncated PCD: header declares {meta.points:,} points, read {len(cloud.pc_data):,}"
        )
    return _xyz_from_structured(cloud.pc_data, filename), 1.0, None, "metres (PCD has no units)"


# --- LAS / LAZ (laspy + lazrs) ---------------------------------------------


# LAS header fields (ASPRS LAS 1.0-1.4, little-endian): byte offsets.
_LAS_HEADER_BYTES = 227
_LAS_OFFSET_TO_POINTS, _LAS_FORMAT, _LAS_LEGACY_COUNT, _LAS_COUNT_14 = 96, 104, 107, 247  # format: u8, then u16 length
_LAS_14_HEADER_BYTES = 375
_LAZ_COMPRESSED_BIT = 0x80  # laszip marks compressed point formats by bit 7
# A LAZ point takes ~1-4 bytes; a cloud of one point repeated compresses to far less, never below this.
_LAZ_MIN_BYTES_PER_POINT = 0.05
_LAZ_CHUNK_TABLE_HEAD = 8  # u32 version, u32 number of chunks


def _check_las_header(data: bytes, filename: str, max_points: int) -> None:
    """The header's point count and a LAZ file's chunk table against the file's size, before laspy allocates."""
    if len(data) < _LAS_HEADER_BYTES:
        raise TerrainError(f"{filename}: truncated LAS header ({len(data)} bytes)")
    (start,) = struct.unpack_from("<I", data, _LAS_OFFSET_TO_POINTS)
    fmt, record = struct.unpack_from("<BH", data, _LAS_FORMAT)
    (count,) = struct.unpack_from("<I", data, _LAS_LEGACY_COUNT)
    if data[25] >= 4 and len(data) >= _LAS_14_HEADER_BYTES:
        count = max(count, struct.unpack_from("<Q", data, _LAS_COUNT_14)[0])
    _check_count(count, max_points, filename)
    if not _LAS_HEADER_BYTES <= start <= len(data):
        raise TerrainError(f"{filename}: corrupt LAS header: points start at byte {start:,} of {len(data):,}")
    body = len(data) - start
    if not fmt & _LAZ_COMPRESSED_BIT:
        if record == 0 or count * record > body:
            raise TerrainError(
                f"{filename}: truncated LAS: header declares {count:,} points of {record} bytes, file holds {body:,}"
            )
        return
    if count * _LAZ_MIN_BYTES_PER_POINT > body:
        raise TerrainError(f"{filename}: corrupt LAZ header: {count:,} points cannot fit in {body:,} bytes")
    if body < 8:
        raise TerrainError(f"{filename}: truncated LAZ (no chunk table offset)")
    (table,) = struct.unpack_from("<q", data, start)
    if table == -1 and len(data) >= start + 16:  # written while streaming: the offset is in the last 8 bytes
        (table,) = struct.unpack_from("<q", data, len(data) - 8)
    if not start + 8 <= table <= len(data) - _LAZ_CHUNK_TABLE_HEAD:
        raise TerrainError(f"{filename}: corrupt LAZ chunk table offset {table:,} (file is {len(data):,} bytes)")
    _, chunks = struct.unpack_from("<II", data, table)
    if chunks == 0 or chunks > max(count, 1) or chunks > table - start:
        raise TerrainError(
            f"{filename}: corrupt LAZ chunk table: {chunks:,} chunks for {count:,} points in {table - start:,} bytes"
        )


def _read_las(data: bytes, filename: str, max_points: int):
    import laspy

    if not data.startswith(b"LASF"):
        raise TerrainError(f"{filename}: not a LAS/LAZ file (no LASF signature)")
    _check_las_header(data, filename, max_points)
    with laspy.open(io.BytesIO(data)) as reader:
        header = reader.header
        _check_count(header.point_count, max_points, filename)
        if header.point_count == 0:
            raise TerrainError(f"{filename}: zero points (LAS header point count 0)")
        las = reader.read()
    n = len(las.points)
    if n != header.point_count:
        raise TerrainError(f"{filename}: truncated LAS: header declares {header.point_count:,} points, read {n:,}")
    # Integer records times scale: subtract the header offset here so float64 keeps the precision.
    scales, offsets = np.asarray(header.scales), np.asarray(header.offsets)
    ints = np.column_stack([np.asarray(las.X), np.asarray(las.Y), np.asarray(las.Z)]).astype(np.float64)
    xyz = ints * scales + offsets
    xy_unit, z_unit, units = las_units_m(header.vlrs)
    noise = np.isin(np.asarray(las.classification), LAS_NOISE_CLASSES)
    crs, geographic = las_crs(header.vlrs)
    if crs is not None and units.startswith("metres (no CRS"):
        units = "metres (the CRS names no linear unit)" if not geographic else "degrees (geographic CRS)"
    if geographic:  # degrees: the cleaning turns them into metres where they are plausible angles
        xy_unit = 1.0
    return xyz, (xy_unit, xy_unit, z_unit), noise, units, crs, geographic


GEOKEY_MODEL_TYPE = 1024
MODEL_TYPE_GEOGRAPHIC = 2


def las_crs(vlrs) -> tuple[str | None, bool]:
    """The CRS a LAS file declares (GeoTIFF keys or WKT), described, and whether it is geographic (degrees)."""
    for vlr in vlrs:
        keys = getattr(vlr, "geo_keys", None)
        if keys is not None:
            by_id = {k.id: k.value_offset for k in keys if k.tiff_tag_location == 0}
            geographic = by_id.get(GEOKEY_MODEL_TYPE) == MODEL_TYPE_GEOGRAPHIC
            return ("geographic" if geographic else "projected") + " CRS (GeoTIFF keys)", geographic
        wkt = getattr(vlr, "string", None)
        if isinstance(wkt, str) and wkt.strip():
            geographic = wkt.lstrip().upper().startswith(("GEOGCS", "GEOGCRS", "GEODCRS"))
            return ("geographic" if geographic else "projected") + " CRS (WKT)", geographic
    return None, False


_WKT_UNIT = re.compile(r'(?:LENGTH)?UNIT\s*\[\s*"([^"]+)"\s*,\s*([0-9.eE+-]+)')


def las_units_m(vlrs) -> tuple[float, float, str]:
    """(horizontal, vertical) metres per file unit from a LAS file's CRS records, and where they came from.

    GeoTIFF keys (ProjLinearUnits 3076, GeogLinearUnits 2052, VerticalUnits 4099: EPSG 9001 metre,
    9002 foot, 9003 US survey foot) or the WKT's linear UNIT entries (the first is horizontal, the
    last vertical). No CRS: metres.
    """
    horizontal = vertical = None
    source = "metres (no CRS in the file)"
    for vlr in vlrs:
        keys = getattr(vlr, "geo_keys", None)
        if keys is not None:
            by_id = {k.id: k.value_offset for k in keys if k.tiff_tag_location == 0}
            code = by_id.get(GEOKEY_PROJ_LINEAR_UNITS, by_id.get(GEOKEY_GEOG_LINEAR_UNITS))
            if code in EPSG_LINEAR_UNITS_M:
                horizontal = EPSG_LINEAR_UNITS_M[code]
                source = f"EPSG unit {code} from GeoTIFF keys"
            if by_id.get(GEOKEY_VERTICAL_UNITS) in EPSG_LINEAR_UNITS_M:
                vertical = EPSG_LINEAR_UNITS_M[by_id[GEOKEY_VERTICAL_UNITS]]
        wkt = getattr(vlr, "string", None)
        if isinstance(wkt, str) and wkt:
            linear = [
                (name, float(factor))
                for name, factor in _WKT_UNIT.findall(wkt)
                if not re.search(r"degree|radian|grad|arc", name, re.IGNORECASE)
            ]
            if linear:
                horizontal, vertical = linear[0][1], linear[-1][1]
                source = f"WKT unit {linear[0][0]!r}"
    horizontal = horizontal or METRE
    return horizontal, vertical or horizontal, source


# --- NPY ------------------------------------------------------------------------


def _read_npy(data: bytes, filename: str, max_points: int):
    stream = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(stream)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read_header(stream)
    except ValueError as err:
        raise TerrainError(f"{filename}: not an NPY file ({err})") from None
    if dtype.hasobject:
        raise TerrainError(f"{filename}: NPY holds Python objects (a pickle); only numeric arrays are loaded")
    if dtype.names is not None:
        if len(shape) != 1:
            raise TerrainError(f"{filename}: structured NPY must be 1-D, got shape {shape}")
        _check_count(shape[0], max_points, filename)
    else:
        if len(shape) != 2 or shape[1] < 3:
            raise TerrainError(f"{filename}: NPY must have shape (n, 3) or (n, >3), got {shape}")
        _check_count(shape[0], max_points, filename)
        if not np.issubdtype(dtype, np.number):
            raise TerrainError(f"{filename}: NPY dtype {dtype} is not numeric")
    declared = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
    if declared > len(data) - stream.tell():
        raise TerrainError(f"{filename}: truncated NPY: header declares {shape} ({declared:,} bytes), file holds less")
    arr = np.load(io.BytesIO(data), allow_pickle=False)
    if dtype.names is not None:
        return _xyz_from_structured(arr, filename), 1.0, None, "metres (NPY has no units)"
    return np.asarray(arr[:, :3], dtype=np.float64), 1.0, None, "metres (NPY has no units)"


# --- XYZ / CSV / TXT ---------------------------------------------------------------

_COMMENT = re.compile(rb"^\s*(#|//|%|;|!).*$", re.MULTILINE)
_DELIMITERS = re.compile(rb"[,;\t|]")
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^[+-]?(nan|inf)$", re.IGNORECASE)


_TEXT_MAX_LINE_BYTES = 4096  # a line of numbers and a few extra columns; longer means not a point file
_WHERE = re.compile(r" at row \d+, column \d+")


def text_prefix_problem(data: bytes, filename: str) -> str | None:
    """Why ``data`` cannot be a text point file, from its first line alone (a few microseconds, so the backend
    can ask before it hands the file to the sandbox), or None: a first line longer than any point line."""
    if _suffix(filename) not in TEXT_SUFFIXES or len(data) <= _TEXT_MAX_LINE_BYTES:
        return None
    if data.find(b"\n", 0, _TEXT_MAX_LINE_BYTES * 16) < 0:
        return (
            f"{filename}: no line break in the first {_TEXT_MAX_LINE_BYTES * 16:,} bytes; a point line has at most "
            f"{_TEXT_MAX_LINE_BYTES:,}"
        )
    return None


def _read_text(data: bytes, filename: str, max_points: int):
    if b"\0" in data[:4096]:
        raise TerrainError(f"{filename}: binary data in a text point file")
    lines = data.count(b"\n") + 1
    if len(data) > lines * _TEXT_MAX_LINE_BYTES:
        raise TerrainError(
            f"{filename}: lines of {len(data) // lines:,} bytes on average; a point line has at most "
            f"{_TEXT_MAX_LINE_BYTES:,}"
        )
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise TerrainError(f"{filename}: not UTF-8 text ({err.reason} at byte {err.start})") from None
    body = _DELIMITERS.sub(b" ", _COMMENT.sub(b"", data.replace(b"\r", b"")))
    columns = (0, 1, 2)
    skip = 0  # raw lines before the first numeric one: blank, comment-blanked or header
    for line in body.split(b"\n", 64)[:64]:
        words = line.decode("utf-8").split()
        if words and all(_NUMBER.match(w) for w in words):
            break
        lowered = [w.lower().strip("\"'/") for w in words]
        if {"x", "y", "z"} <= set(lowered):
            columns = (lowered.index("x"), lowered.index("y"), lowered.index("z"))
        skip += 1
    _check_count(body.count(b"\n") + 1 - skip, max_points, filename)
    rest = body.split(b"\n", skip)[-1] if skip else body
    first = next((ln.split() for ln in rest.split(b"\n", 1)[:1] if ln.strip()), [])
    if not rest.strip():
        raise TerrainError(f"{filename}: zero points (no numeric lines)")
    if len(first) <= max(columns):
        raise TerrainError(f"{filename}: needs at least 3 numeric columns, first data line has {len(first)}")
    try:
        xyz = np.loadtxt(io.BytesIO(rest), usecols=columns, ndmin=2, dtype=np.float64)
    except ValueError as err:  # numpy's message quotes the text: name only where it is
        where = _WHERE.search(str(err))
        raise TerrainError(f"{filename}: unreadable text point data{where.group(0) if where else ''}") from None
    return xyz, 1.0, None, "metres (text has no units)"
