"""Crafted terrain files that once hurt the backend (issue 26): each is small, made in memory or as a sparse
temporary file, and must be refused with a reason."""

from __future__ import annotations

import random
import struct
from pathlib import Path

import numpy as np

TERRAINS = Path(__file__).parents[1] / "static" / "terrains"
GOOD = TERRAINS / "bricks.laz"


def _laz_chunk_table(data: bytes) -> int:
    (start,) = struct.unpack_from("<I", data, 96)
    return struct.unpack_from("<q", data, start)[0]


def laz_chunk_count_bomb() -> bytes:
    """bricks.laz with its chunk table saying 0xFFFFFFFF chunks (lazrs once asked for 64 GB and aborted)."""
    data = bytearray(GOOD.read_bytes())
    struct.pack_into("<I", data, _laz_chunk_table(data) + 4, 0xFFFFFFFF)
    return bytes(data)


def laz_corrupt_chunk_table() -> bytes:
    """bricks.laz with garbage in its chunk table's entries: lazrs panics ("capacity overflow"), a Rust panic
    that once killed the terrain thread."""
    data = bytearray(GOOD.read_bytes())
    table = _laz_chunk_table(data)
    garbage = random.Random(2)  # this seed's garbage makes lazrs 0.6 panic rather than report a short read
    data[table + 8 :] = bytes(garbage.randrange(256) for _ in range(len(data) - table - 8))
    return bytes(data)


def laz_point_count_bomb() -> bytes:
    """bricks.laz declaring 14.9 M points in 222 KB."""
    data = bytearray(GOOD.read_bytes())
    struct.pack_into("<I", data, 107, 14_900_000)
    return bytes(data)


def las_point_count_bomb() -> bytes:
    """An uncompressed LAS header declaring 14.9 M points of 20 bytes, with 200 bytes of points."""
    header = bytearray(227)
    header[:4] = b"LASF"
    header[24:26] = bytes([1, 2])
    struct.pack_into("<HIIBHI", header, 94, 227, 227, 0, 0, 20, 14_900_000)
    return bytes(header) + b"\0" * 200


PCD_COUNT_BOMB = (
    b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 100000000 1 1\nWIDTH 1\nHEIGHT 1\n"
    b"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA ascii\n0 0 0\n"
)  # 134 bytes; once grew the backend to 8 GB
PCD_POINTS_BOMB = (
    b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 14900000\nHEIGHT 1\n"
    b"POINTS 14900000\nDATA ascii\n0 0 0\n"
)
PLY_VERTEX_BOMB = (
    b"ply\nformat ascii 1.0\nelement vertex 14900000\nproperty float x\nproperty float y\nproperty float z\n"
    b"element face 2000000000\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n"
)


def npy_shape_bomb() -> bytes:
    """An NPY header declaring (14.9 M, 3) float64 with 24 bytes of data."""
    header = b"{'descr': '<f8', 'fortran_order': False, 'shape': (14900000, 3), }"
    header += b" " * (64 - (10 + len(header) + 1) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + np.zeros(3).tobytes()


BOMBS = {
    "chunk-count.laz": laz_chunk_count_bomb,
    "chunk-table.laz": laz_corrupt_chunk_table,
    "points.laz": laz_point_count_bomb,
    "points.las": las_point_count_bomb,
    "count.pcd": lambda: PCD_COUNT_BOMB,
    "points.pcd": lambda: PCD_POINTS_BOMB,
    "vertices.ply": lambda: PLY_VERTEX_BOMB,
    "shape.npy": npy_shape_bomb,
}


def one_line_xyz(path: Path, size_bytes: int) -> Path:
    """A text 'point file' of one line of ``size_bytes`` digits and spaces (written in 1 MB blocks)."""
    block = b"1 2 3 " * (1024 * 1024 // 6)
    with path.open("wb") as f:
        for _ in range(size_bytes // len(block)):
            f.write(block)
    return path


def sparse_file(path: Path, size_bytes: int) -> Path:
    """A file of ``size_bytes`` that takes no disk (a hole)."""
    with path.open("wb") as f:
        f.truncate(size_bytes)
    return path
