"""A thread-safe wake-up for viser's message buffer (viser 1.1.1, pinned in pyproject.toml).

viser's ``AsyncMessageBuffer.push`` (``viser/infra/_async_message_buffer.py``)
calls ``message_event.set()`` on the thread that changed a handle, the
console's loop, and then again on the event loop through
``call_soon_threadsafe``. ``asyncio.Event`` is not thread-safe: the first
``set()`` walks the event's waiters while the event loop adds one (a page's
connection waiting for messages), and can raise ``RuntimeError: deque mutated
during iteration`` in the console's loop (docs/performance.md).

:func:`install` gives every buffer an event whose ``set()`` off the event
loop's thread only raises the flag (what viser's synchronous readers look at);
the waiters are woken on the loop, by the ``call_soon_threadsafe(set)`` viser
issues after every push (at once, or when an atomic block ends).
"""

from __future__ import annotations

import asyncio
import functools
import threading

from viser.infra import _async_message_buffer

_installed = threading.Lock()


class LoopSafeEvent(asyncio.Event):
    """An ``asyncio.Event`` that may be ``set()`` from any thread; its waiters wake on ``loop``."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._owner_loop = loop

    def set(self) -> None:
        try:
            on_loop = asyncio.get_running_loop() is self._owner_loop
        except RuntimeError:  # no loop runs on this thread
            on_loop = False
        self._value = True
        if on_loop:  # wake them even if another thread raised the flag first
            for waiter in self._waiters:
                if not waiter.done():
                    waiter.set_result(True)


def install() -> None:
    """Make every viser message buffer made from now on use a :class:`LoopSafeEvent` (idempotent)."""
    buffer_class = _async_message_buffer.AsyncMessageBuffer
    with _installed:
        if getattr(buffer_class.__init__, "_loop_safe", False):
            return
        original = buffer_class.__init__

        @functools.wraps(original)
        def init(self, *args, **kwargs) -> None:
            original(self, *args, **kwargs)
            self.message_event = LoopSafeEvent(self.event_loop)

        init._loop_safe = True  # type: ignore[attr-defined]
        buffer_class.__init__ = init
