"""Pose updates delivered to real browsers: N headless chromium pages on one console, counting frames.

Each page is a real viser client (Playwright driving Debian chromium, software
WebGL, its 3D view at the tests' quarter DPR), so the WebSocket handshake and
whatever the client sends back are viser's own. Playwright reports every WebSocket frame the page receives; a
frame counts when its decompressed payload carries a robot pose update
(``batched_positions``), the same test as ``console_bench._Counter``. The pages and their counting run in
a process of their own (``browser_delivery_elsewhere``).
"""

from __future__ import annotations

import multiprocessing
import queue
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zstandard

sys.path.insert(0, str(Path(__file__).parents[1]))  # the repo root: tests.test_console_browser
from tests.browser import launch, new_page  # the browser the console's tests drive, their quarter-DPR 3D view

VIEWPORT = {"width": 640, "height": 480}  # software WebGL on 2 cores: small pages
POSE_KEY = b"batched_positions"
LOAD_TIMEOUT_MS = 180_000


def _has_pose(frame: Any, unzstd: zstandard.ZstdDecompressor) -> bool:
    if not isinstance(frame, (bytes, bytearray)) or len(frame) < 16:
        return False
    inner_len = int.from_bytes(frame[:8], "little")
    packed_len = int.from_bytes(frame[8:16], "little")
    try:
        inner = unzstd.decompress(bytes(frame[16 : 16 + packed_len]), max_output_size=inner_len)
    except zstandard.ZstdError:
        return False
    return POSE_KEY in inner


def browser_delivery(url: str, n_pages: int, warmup_s: float = 3.0, measure_s: float = 10.0) -> dict[str, Any]:
    """Open ``n_pages`` pages on the console at ``url``; pose frames per second each received over ``measure_s``,
    and the window measured (``from_s``, ``to_s``: ``time.monotonic``, the same clock in every process here)."""
    from playwright.sync_api import sync_playwright

    unzstd = zstandard.ZstdDecompressor()
    counts = [0] * n_pages
    armed = [False]

    def watch(page: Any, index: int) -> None:
        def on_socket(ws: Any) -> None:
            def on_frame(payload: Any) -> None:
                if armed[0] and _has_pose(payload, unzstd):
                    counts[index] += 1

            ws.on("framereceived", on_frame)

        page.on("websocket", on_socket)

    with sync_playwright() as pw:
        browser = launch(pw)
        try:
            pages = []
            t_open = time.monotonic()
            for index in range(n_pages):
                page = new_page(browser, VIEWPORT)
                watch(page, index)
                page.goto(url)
                pages.append(page)
            for page in pages:
                page.get_by_role("button", name="E-STOP").wait_for(timeout=LOAD_TIMEOUT_MS)
            opened_s = time.monotonic() - t_open
            pages[0].wait_for_timeout(warmup_s * 1e3)  # Playwright delivers the frame events while it waits
            armed[0] = True
            t0 = time.monotonic()
            pages[0].wait_for_timeout(measure_s * 1e3)
            armed[0] = False
            t1 = time.monotonic()
        finally:
            browser.close()
    rates = np.asarray(counts, dtype=float) / (t1 - t0)
    return {
        "pages": n_pages,
        "pose_updates_per_s_per_page": [round(float(r), 1) for r in rates],
        "mean": float(rates.mean()),
        "min": float(rates.min()),
        "pages_opened_s": opened_s,
        "from_s": t0,
        "to_s": t1,
    }


def _deliver_to(url: str, n_pages: int, out: Any) -> None:
    out.put(browser_delivery(url, n_pages))


def browser_delivery_elsewhere(url: str, n_pages: int, scene_updates: Callable[[], int]) -> dict[str, Any]:
    """:func:`browser_delivery` from a spawned process of its own, beside the console's scene updates per second
    over the same window (``scene_updates()``: the console's counter, sampled here every 50 ms). Playwright's
    frame events and their decompression cost CPU and the GIL: in the console's process they would compete
    with what is measured, as browsers on the operators' own machines do not."""
    context = multiprocessing.get_context("spawn")
    out = context.Queue()
    child = context.Process(target=_deliver_to, args=(url, n_pages, out), name="bench-browsers")
    child.start()
    samples: list[tuple[float, int]] = []
    try:
        while True:
            samples.append((time.monotonic(), scene_updates()))
            try:
                result = out.get(timeout=0.05)
                break
            except queue.Empty:
                if not child.is_alive():
                    why = f"the browser process ended without a result (exit code {child.exitcode})"
                    raise RuntimeError(why) from None
    finally:
        child.join(30.0)
        if child.is_alive():
            child.kill()
    times, counts = np.array(samples, dtype=float).T
    updates = np.interp([result["from_s"], result["to_s"]], times, counts)
    result["scene_updates_per_s"] = float(updates[1] - updates[0]) / (result["to_s"] - result["from_s"])
    return result
