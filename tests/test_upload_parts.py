"""Uploads in parts (backend.service.upload_parts) without a backend: assembly, retries, and every malformed or
out-of-order part refused with one line naming the problem."""

import pytest

from backend.service.upload_parts import PartError, UploadParts, part_fields

FILE = bytes(range(256)) * 40  # 10,240 bytes


def _send(parts: UploadParts, sender: str, data: bytes, part: int, size: int | None = None):
    result = None
    for offset in range(0, len(data), part):
        chunk = data[offset : offset + part]
        result = parts.take(sender, "f.xyz", size or len(data), offset, len(chunk), lambda c=chunk: c)
    return result


def test_parts_in_order_give_the_whole_file_once_and_only_at_the_last() -> None:
    parts = UploadParts(max_bytes=1 << 20, part_bytes=4096)
    first = parts.take("ana", "f.xyz", len(FILE), 0, 4096, lambda: FILE[:4096])
    assert first is None and parts.open == 1
    done = _send(parts, "ana", FILE, 4096)  # starts again at 0: replaces the upload in progress
    assert bytes(done) == FILE and parts.open == 0
    one = parts.take("ana", "f.xyz", 10, 0, 10, lambda: FILE[:10])  # a file of one part
    assert bytes(one) == FILE[:10]


def test_parts_a_retried_last_part_is_answered_again_not_written_twice() -> None:
    parts = UploadParts(max_bytes=1 << 20, part_bytes=4096)
    assert parts.take("ana", "f.xyz", len(FILE), 0, 4096, lambda: FILE[:4096]) is None
    reads = []
    assert parts.take("ana", "f.xyz", len(FILE), 0 + 4096, 4096, lambda: reads.append(1) or FILE[4096:8192]) is None
    assert parts.take("ana", "f.xyz", len(FILE), 4096, 4096, lambda: reads.append(2) or b"x" * 4096) is None
    assert reads == [1]  # the retry was not read
    done = parts.take("ana", "f.xyz", len(FILE), 8192, len(FILE) - 8192, lambda: FILE[8192:])
    assert bytes(done) == FILE


def test_parts_two_senders_assemble_apart() -> None:
    parts = UploadParts(max_bytes=1 << 20, part_bytes=4096)
    other = bytes(reversed(FILE))
    assert parts.take("ana", "f.xyz", len(FILE), 0, 4096, lambda: FILE[:4096]) is None
    assert parts.take("bob", "f.xyz", len(other), 0, 4096, lambda: other[:4096]) is None
    assert bytes(_send(parts, "bob", other, 4096)) == other
    assert bytes(_send(parts, "ana", FILE, 4096)) == FILE


@pytest.mark.parametrize(
    ("size", "offset", "length", "reason"),
    [
        (1 << 21, 0, 100, "2,097,152 bytes is over the 1,048,576 byte limit"),
        (100_000, 0, 5000, "a part of 5,000 bytes is over the 4,096 byte part limit"),
        (1000, 900, 200, "a part at 900 of 200 bytes runs past the file's 1,000"),
        (10_000, 4096, 4096, "a part at 4,096 with no upload in progress: start at offset 0"),
    ],
)
def test_parts_refuse_sizes_and_places_that_cannot_be(size, offset, length, reason) -> None:
    parts = UploadParts(max_bytes=1 << 20, part_bytes=4096)
    with pytest.raises(PartError, match=reason):
        parts.take("ana", "f.xyz", size, offset, length, lambda: bytes(length))
    assert parts.open == 0


def test_parts_out_of_order_or_a_changed_size_drop_the_upload() -> None:
    parts = UploadParts(max_bytes=1 << 20, part_bytes=4096)
    parts.take("ana", "f.xyz", len(FILE), 0, 4096, lambda: FILE[:4096])
    with pytest.raises(PartError, match="a part at 8,192, but 4,096 bytes came before it"):
        parts.take("ana", "f.xyz", len(FILE), 8192, 2048, lambda: FILE[8192:])
    assert parts.open == 0
    parts.take("ana", "f.xyz", len(FILE), 0, 4096, lambda: FILE[:4096])
    with pytest.raises(PartError, match="the file's size changed from 10,240 to 20,000 bytes"):
        parts.take("ana", "f.xyz", 20_000, 4096, 4096, lambda: FILE[4096:8192])
    assert parts.open == 0
    parts.take("ana", "f.xyz", len(FILE), 0, 4096, lambda: FILE[:4096])
    with pytest.raises(PartError, match="a part said 4,096 bytes and carried 3"):
        parts.take("ana", "f.xyz", len(FILE), 4096, 4096, lambda: b"abc")


def test_parts_at_most_max_open_senders_and_idle_uploads_are_dropped() -> None:
    now = [0.0]
    parts = UploadParts(max_bytes=1 << 20, part_bytes=4096, max_open=2, idle_s=30.0, clock=lambda: now[0])
    for sender in ("ana", "bob"):
        parts.take(sender, "f.xyz", len(FILE), 0, 4096, lambda: FILE[:4096])
    with pytest.raises(PartError, match="busy: 2 uploads in parts already in progress"):
        parts.take("cy", "f.xyz", len(FILE), 0, 4096, lambda: FILE[:4096])
    now[0] = 31.0  # both went quiet: dropped when the next part comes
    assert parts.take("cy", "f.xyz", len(FILE), 0, 4096, lambda: FILE[:4096]) is None and parts.open == 1
    with pytest.raises(PartError, match="no upload in progress"):
        parts.take("ana", "f.xyz", len(FILE), 4096, 4096, lambda: FILE[4096:8192])


@pytest.mark.parametrize(
    ("params", "expected"),
    [
        ({"name": "a.xyz"}, None),
        ({"size": "100", "offset": "0"}, (100, 0)),
        ({"size": "100"}, "whole numbers"),
        ({"size": "1e3", "offset": "0"}, "whole numbers"),
        ({"size": "x", "offset": "y"}, "whole numbers"),
        ({"size": "0", "offset": "0"}, "size > 0 and offset >= 0"),
        ({"size": "10", "offset": "-1"}, "size > 0 and offset >= 0"),
    ],
)
def test_part_fields_read_or_refuse_the_selector(params, expected) -> None:
    if expected is None or isinstance(expected, tuple):
        assert part_fields(params) == expected
    else:
        with pytest.raises(PartError, match=expected):
            part_fields(params)
