"""console.viser_events: viser's message buffer may be pulsed from the console's thread without racing the loop."""

from __future__ import annotations

import asyncio
import threading

import pytest
from viser.infra._async_message_buffer import AsyncMessageBuffer

from console.viser_events import LoopSafeEvent, install


@pytest.fixture
def loop():
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, name="viser-like-loop")
    thread.start()
    yield loop
    loop.call_soon_threadsafe(loop.stop)
    thread.join(5.0)
    loop.close()


def _waiting(loop, event: asyncio.Event, count: int):
    """``count`` tasks on ``loop`` parked on ``event.wait()``; returns their futures once all are parked."""
    futures = [asyncio.run_coroutine_threadsafe(event.wait(), loop) for _ in range(count)]
    parked = asyncio.run_coroutine_threadsafe(asyncio.sleep(0.05), loop)
    parked.result(5.0)
    assert len(event._waiters) == count
    return futures


def test_a_set_from_another_thread_raises_the_flag_and_leaves_the_waiters_to_the_loop(loop):
    event = asyncio.run_coroutine_threadsafe(_make(loop), loop).result(5.0)
    futures = _waiting(loop, event, 3)
    event.set()  # this thread is not the loop's: a plain asyncio.Event would resolve the waiters from here
    assert event.is_set()
    assert not any(w.done() for w in event._waiters)
    loop.call_soon_threadsafe(event.set)  # as viser follows every push; the flag is already up
    assert all(f.result(5.0) is True for f in futures)


def test_a_set_on_the_loop_wakes_the_waiters_as_asyncio_event_does(loop):
    event = asyncio.run_coroutine_threadsafe(_make(loop), loop).result(5.0)
    futures = _waiting(loop, event, 2)
    loop.call_soon_threadsafe(event.set)
    assert all(f.result(5.0) is True for f in futures)
    loop.call_soon_threadsafe(event.clear)
    asyncio.run_coroutine_threadsafe(asyncio.sleep(0), loop).result(5.0)
    assert not event.is_set()


def test_install_gives_every_new_viser_buffer_the_loop_safe_event_once(loop):
    install()
    install()  # idempotent: one wrapper
    buffer = AsyncMessageBuffer(loop, persistent_messages=False)
    assert isinstance(buffer.message_event, LoopSafeEvent)
    assert getattr(AsyncMessageBuffer.__init__, "__wrapped__", None) is not None
    assert not hasattr(AsyncMessageBuffer.__init__.__wrapped__, "_loop_safe")


async def _make(loop) -> LoopSafeEvent:
    return LoopSafeEvent(loop)
