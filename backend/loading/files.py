"""Terrain files on the backend's machine: only regular files inside the configured terrain folders.

A ``terrain`` command names a file by path. :func:`resolve_terrain_path`
decides, without opening anything, whether it may be read: the path (relative
paths are taken inside each folder in turn) is resolved with every link
followed, and the result must lie inside one of the folders (themselves
resolved), be a regular file and be at most ``max_bytes`` long. Anything else
is refused at once with a :class:`TerrainFileError` whose text is one of a
few fixed sentences: never a byte of the file, and for a path outside the
folders the same sentence whether it exists or not.

:func:`read_terrain_file` then reads the resolved file: opened with
``O_NONBLOCK | O_NOFOLLOW`` (a FIFO swapped in cannot block, a link swapped
in is not followed), checked again on the open descriptor (regular, size),
and read in place into one buffer of the size it had; a file that changes
size meanwhile is refused.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

BUNDLED_TERRAINS = Path(__file__).parents[2] / "static" / "terrains"


class TerrainFileError(ValueError):
    """A terrain path that may not be read; the text names the request, never the file's contents."""


def _outside(name: str) -> TerrainFileError:
    return TerrainFileError(f"{name}: no such terrain in the terrain folders")


def resolve_terrain_path(path: str, folders: tuple[Path, ...], max_bytes: int) -> Path:
    """The real path of ``path`` if it is a regular file of at most ``max_bytes`` inside one of ``folders``."""
    name = Path(path).name or "terrain"
    if not path or "\0" in path:
        raise _outside(name)
    for folder in folders:
        root = Path(os.path.realpath(folder))
        candidate = Path(os.path.realpath(os.path.join(root, path)))  # an absolute path stays itself
        if not candidate.is_relative_to(root) or candidate == root:
            continue
        try:
            info = os.stat(candidate)
        except OSError:
            continue
        if not stat.S_ISREG(info.st_mode):
            raise TerrainFileError(f"{name}: not a regular file")
        _check_size(name, info.st_size, max_bytes)
        return candidate
    raise _outside(name)


def read_terrain_file(path: Path, max_bytes: int) -> bytearray:
    """The bytes of the regular file ``path`` (no link followed at its last step), at most ``max_bytes``."""
    name = path.name
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as err:
        raise TerrainFileError(f"{name}: cannot be opened ({os.strerror(err.errno or 0).lower()})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise TerrainFileError(f"{name}: not a regular file")
        _check_size(name, info.st_size, max_bytes)
        data = bytearray(info.st_size)  # read in place: the file is held once
        view, done = memoryview(data), 0
        while done < len(data) and (n := os.readv(fd, [view[done:]])) > 0:
            done += n
        if done < len(data) or os.read(fd, 1):
            raise TerrainFileError(f"{name}: changed size while being read")
        return data
    finally:
        os.close(fd)


def _check_size(name: str, size: int, max_bytes: int) -> None:
    if size > max_bytes:
        raise TerrainFileError(f"{name}: {size:,} bytes is over the {max_bytes:,} byte limit")
    if size == 0:
        raise TerrainFileError(f"{name}: empty file")
