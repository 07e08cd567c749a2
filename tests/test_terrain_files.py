"""The terrain command's file access: only regular files inside the terrain folders, checked without opening,
refusals that never quote a file or say whether an outside path exists."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from backend.loading.files import TerrainFileError, read_terrain_file, resolve_terrain_path
from tests.hostile_files import GOOD, sparse_file

LIMIT = 256 * 1024 * 1024


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    terrains = tmp_path / "terrains"
    terrains.mkdir()
    (terrains / "bricks.laz").write_bytes(GOOD.read_bytes())
    (terrains / "sub").mkdir()
    (terrains / "inside-link.laz").symlink_to(terrains / "bricks.laz")
    (terrains / "out-link.laz").symlink_to("/etc/passwd")
    (terrains / "zero.xyz").symlink_to("/dev/zero")
    os.mkfifo(terrains / "fifo.xyz")
    sparse_file(terrains / "sparse.xyz", 2 * 1024**3)
    return terrains


def _words(path: str) -> set[str]:
    """Every run of 3+ letters or digits in a file (what a refusal must not quote)."""
    import re

    return set(re.findall(r"[A-Za-z0-9_]{3,}", Path(path).read_text(errors="replace")))


@pytest.mark.parametrize(
    ("request_path", "reason"),
    [
        ("/etc/passwd", "passwd: no such terrain in the terrain folders"),
        ("../../etc/hostname", "hostname: no such terrain in the terrain folders"),
        ("../../../../../../etc/shadow", "shadow: no such terrain in the terrain folders"),
        ("/etc/no-such-file", "no-such-file: no such terrain in the terrain folders"),
        ("out-link.laz", "out-link.laz: no such terrain in the terrain folders"),
        ("zero.xyz", "zero.xyz: no such terrain in the terrain folders"),
        ("/dev/zero", "zero: no such terrain in the terrain folders"),
        ("sub", "sub: not a regular file"),
        (".", "terrain: no such terrain in the terrain folders"),
        ("fifo.xyz", "fifo.xyz: not a regular file"),
        ("sparse.xyz", "sparse.xyz: 2,147,483,648 bytes is over the 268,435,456 byte limit"),
        ("missing.laz", "missing.laz: no such terrain in the terrain folders"),
    ],
)
def test_terrain_files_refuses_anything_but_a_regular_file_inside_the_folders(folder, request_path, reason):
    t0 = time.monotonic()
    with pytest.raises(TerrainFileError) as refused:
        resolve_terrain_path(request_path, (folder,), LIMIT)
    assert time.monotonic() - t0 < 0.1
    assert str(refused.value) == reason
    for secret in ("/etc/passwd", "/etc/hostname"):
        if request_path.endswith(Path(secret).name) and os.access(secret, os.R_OK):
            assert not _words(secret) & set(str(refused.value).replace(":", " ").split()) - {Path(secret).name}


def test_terrain_files_an_outside_path_reads_the_same_whether_it_exists_or_not(folder):
    messages = []
    for path in ("/etc/hostname", "/etc/no-such-hostname"):
        with pytest.raises(TerrainFileError) as refused:
            resolve_terrain_path(path, (folder,), LIMIT)
        messages.append(str(refused.value).split(":", 1)[1])
    assert messages[0] == messages[1]


def test_terrain_files_reads_a_file_inside_a_folder_also_through_an_inside_link(folder):
    for name in ("bricks.laz", str(folder / "bricks.laz"), "inside-link.laz", "sub/../bricks.laz"):
        path = resolve_terrain_path(name, (Path("/nonexistent"), folder), LIMIT)
        assert path == (folder / "bricks.laz").resolve()
        assert bytes(read_terrain_file(path, LIMIT)) == GOOD.read_bytes()


def test_terrain_files_read_never_blocks_or_follows_a_swapped_in_fifo_or_link(folder):
    """What the resolver passed may be swapped before the worker opens it: a FIFO or a link there is refused."""
    path = resolve_terrain_path("bricks.laz", (folder,), LIMIT)
    path.unlink()
    os.mkfifo(path)
    t0 = time.monotonic()
    with pytest.raises(TerrainFileError, match="not a regular file"):
        read_terrain_file(path, LIMIT)
    assert time.monotonic() - t0 < 0.1
    path.unlink()
    path.symlink_to("/etc/passwd")
    with pytest.raises(TerrainFileError, match="cannot be opened"):
        read_terrain_file(path, LIMIT)
    path.unlink()
    sparse_file(path, LIMIT + 1)
    with pytest.raises(TerrainFileError, match="over the 268,435,456 byte limit"):
        read_terrain_file(path, LIMIT)


def test_the_bundled_terrain_folder_and_its_index_are_where_the_loaders_look():
    from backend.loading.files import BUNDLED_TERRAINS
    from backend.loading.index import SAMPLES_INDEX

    assert (BUNDLED_TERRAINS / "bricks.laz").is_file() and SAMPLES_INDEX.is_file()
