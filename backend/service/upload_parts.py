"""Terrain uploads in parts: a large file crosses as a sequence of small queries, assembled here.

Why: zenoh hands a query's payload to Python only as a whole copy (``ZBytes.to_bytes``), made while the
callback holds the GIL, and the control loop needs the GIL every 2 ms; the copy of a part of at most
``part_bytes`` (1 MiB) costs the loop less than a tick (docs/performance.md has the figures).

Contract of :class:`UploadParts` (thread-safe: zenoh may run two queries' callbacks at once):

- A part names the whole file's ``size`` and its own ``offset``. The part at offset 0 opens the sender's
  upload (replacing one it had in progress); every next part must start where the bytes so far end. The same
  last part again (a retry whose answer was lost) is answered again and not written twice.
- The part that completes the file returns the assembled bytes (an anonymous ``mmap``, bytes-like: the caller
  hands it to the terrain worker); earlier parts return None and are answered at once.
- Refusals (``PartError``, one line naming the problem): sizes over ``max_bytes``, a part over
  ``part_bytes``, a part out of order or past the end, a size that changes, more than ``max_open`` senders
  uploading at once. An upload that got no part for ``idle_s`` is dropped (checked as parts come).
"""

from __future__ import annotations

import mmap
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

PART_BYTES = 1024 * 1024  # a part's largest payload (the config's ``upload_part_bytes``)
IDLE_S = 30.0  # an upload with no part for this long is dropped
MAX_OPEN = 2  # senders uploading in parts at once


class PartError(ValueError):
    """A part refused: the message is the reason, one line."""


@dataclass
class _Upload:
    name: str
    data: mmap.mmap  # anonymous: its pages are zero until written (a bytearray is cleared whole, GIL held)
    received: int = 0
    last_part: tuple[int, int] = (-1, -1)  # (offset, length) of the last part written
    heard_s: float = field(default_factory=time.monotonic)


def part_fields(params: dict[str, str]) -> tuple[int, int] | None:
    """(size, offset) of a part from its selector parameters; None for a whole file in one query."""
    if "size" not in params and "offset" not in params:
        return None
    try:
        size, offset = int(params["size"]), int(params["offset"])
    except (KeyError, ValueError):
        raise PartError("a part needs whole numbers size=<file bytes> and offset=<bytes before it>") from None
    if size <= 0 or offset < 0:
        raise PartError(f"a part needs size > 0 and offset >= 0, got size {size}, offset {offset}")
    return size, offset


class UploadParts:
    """The uploads in parts in progress, by sender (see the module docstring)."""

    def __init__(self, max_bytes: int, part_bytes: int = PART_BYTES, *, idle_s: float = IDLE_S,
                 max_open: int = MAX_OPEN, clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        self.max_bytes, self.part_bytes, self.idle_s, self.max_open = max_bytes, part_bytes, idle_s, max_open
        self._clock = clock
        self._uploads: dict[str, _Upload] = {}
        self._lock = threading.Lock()

    @property
    def open(self) -> int:
        return len(self._uploads)

    def whole_problem(self, name: str, size: int) -> str | None:
        """Why a file of ``size`` bytes sent whole in one query is refused (before it is copied), or None."""
        if size > self.max_bytes:
            return self._over_limit(name, size)
        if size > self.part_bytes:
            return (
                f"{name}: {size:,} bytes in one query; send a file over {self.part_bytes:,} bytes in parts "
                "(size and offset, docs/protocol.md)"
            )
        return None

    def _over_limit(self, name: str, size: int) -> str:
        return f"{name}: {size:,} bytes is over the {self.max_bytes:,} byte limit"

    def take(self, sender: str, name: str, size: int, offset: int, length: int,
             read: Callable[[], bytes]) -> mmap.mmap | None:  # fmt: skip
        """Write the part (``length`` bytes at ``offset`` of a ``size``-byte file; ``read()`` copies them out of
        zenoh, called only once the part is accepted); the whole file when this part completes it, else None.
        PartError when refused (the sender's upload in progress is dropped, except for a busy refusal)."""
        if length > self.part_bytes:
            raise PartError(f"{name}: a part of {length:,} bytes is over the {self.part_bytes:,} byte part limit")
        if size > self.max_bytes:
            raise PartError(self._over_limit(name, size))
        if offset + length > size:
            raise PartError(f"{name}: a part at {offset:,} of {length:,} bytes runs past the file's {size:,}")
        with self._lock:
            now = self._clock()
            for who in [w for w, u in self._uploads.items() if now - u.heard_s > self.idle_s]:
                del self._uploads[who]
            upload = self._uploads.get(sender)
            if offset == 0:
                if upload is None and len(self._uploads) >= self.max_open:
                    raise PartError(f"{name}: busy: {len(self._uploads)} uploads in parts already in progress")
                upload = self._uploads[sender] = _Upload(name, mmap.mmap(-1, size))
            elif upload is None:
                raise PartError(f"{name}: a part at {offset:,} with no upload in progress: start at offset 0")
            elif len(upload.data) != size:
                del self._uploads[sender]
                raise PartError(f"{name}: the file's size changed from {len(upload.data):,} to {size:,} bytes")
            elif (offset, length) == upload.last_part:
                upload.heard_s = now
                return None  # a retry of the last part: already written
            elif offset != upload.received:
                del self._uploads[sender]
                raise PartError(f"{name}: a part at {offset:,}, but {upload.received:,} bytes came before it")
            upload.heard_s = now
        part = read()  # outside the lock: other senders' parts need not wait for this copy
        if len(part) != length:
            raise PartError(f"{name}: a part said {length:,} bytes and carried {len(part):,}")
        with self._lock:
            if self._uploads.get(sender) is not upload:
                raise PartError(f"{name}: the upload was restarted while this part came")
            upload.data[offset : offset + length] = part
            upload.received, upload.last_part = offset + length, (offset, length)
            if upload.received < size:
                return None
            del self._uploads[sender]
            return upload.data
