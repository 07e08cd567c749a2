"""Pose updates delivered to real browsers: N headless chromium pages on one console, each counting in the page.

Each page is a real viser client (Playwright driving Debian chromium, software
WebGL), so the WebSocket handshake, its Origin and whatever the client sends
back are viser's own (a raw WebSocket client is refused by the console's Origin
guard, ``console/web_guard.py``). viser's client opens its WebSocket in a Web
Worker that decodes each frame and posts the batch to the page; an init script
(:data:`COUNT_JS`) wraps the page's ``Worker`` and counts, in the page, every
decoded batch that moves one of the robot's meshes: one per scene update the
console sent (``console.scene.RobotScene.update``; viser sends only values that
changed, so the robot must move: the bench walks it in a circle). Rates come
from each page's own counter and clock read twice, ``measure_s`` apart.

Run by ``make bench`` through ``bench/console_bench.py``; on its own:
``.venv/bin/python bench/console_bench.py --pages 1 10`` (a quiet machine:
ten software-WebGL pages load two cores fully).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))  # the repo root: tests.test_console_browser
from tests.test_console_browser import CHROMIUM, CHROMIUM_ARGS  # the browser the console's tests drive

VIEWPORT = {"width": 640, "height": 480}  # software WebGL on 2 cores: small pages
POSE_PREFIX = "/robot/"  # the robot's batched meshes (console.scene.RobotScene.set_robot)
LOAD_TIMEOUT_MS = 180_000
COUNT_JS = (
    "(() => { window.__poseUpdates = 0; const Native = window.Worker;"
    " const pose = (m) => m.type === 'SceneNodeUpdateMessage' && (m.name || '').startsWith('" + POSE_PREFIX + "')"
    " && m.updates && ('batched_positions' in m.updates || 'batched_wxyzs' in m.updates);"
    " window.Worker = class extends Native { constructor(...args) { super(...args);"
    " this.addEventListener('message', (event) => { const d = event.data;"
    " if (d && d.type === 'message_batch' && d.messages.some(pose)) window.__poseUpdates += 1; }); } }; })();"
)
READ_JS = "() => [window.__poseUpdates, Date.now()]"


def browser_delivery(url: str, n_pages: int, probe: Callable[[], tuple[int, float]], warmup_s: float = 3.0,
                     measure_s: float = 10.0) -> dict[str, Any]:  # fmt: skip
    """Open ``n_pages`` pages on the console at ``url``; the pose updates per second each page received over
    ``measure_s``, beside the console's own scene updates per second and its CPU. ``probe()``: the console's
    (scene updates so far, CPU seconds its loop spent posing the scene)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            pages = []
            t_open = time.monotonic()
            for _ in range(n_pages):
                page = browser.new_context(viewport=VIEWPORT).new_page()
                page.add_init_script(COUNT_JS)
                page.goto(url)
                pages.append(page)
            for page in pages:
                page.get_by_role("button", name="E-STOP").wait_for(timeout=LOAD_TIMEOUT_MS)
            opened_s = time.monotonic() - t_open
            pages[0].wait_for_timeout(warmup_s * 1e3)
            first = [page.evaluate(READ_JS) for page in pages]
            t0, (updates0, posing0), cpu0 = time.monotonic(), probe(), time.process_time()
            pages[0].wait_for_timeout(measure_s * 1e3)
            elapsed, (updates1, posing1), cpu = time.monotonic() - t0, probe(), time.process_time() - cpu0
            last = [page.evaluate(READ_JS) for page in pages]
        finally:
            browser.close()
    pairs = zip(first, last, strict=True)
    rates = np.array([(n1 - n0) / max(1e-3, (ms1 - ms0) / 1e3) for (n0, ms0), (n1, ms1) in pairs])
    updates = max(1, updates1 - updates0)
    return {
        "clients": n_pages,
        "scene_updates_per_s": (updates1 - updates0) / elapsed,
        "pose_updates_per_s_per_page": [round(float(r), 1) for r in rates],
        "pose_updates_per_s_per_client_mean": float(rates.mean()),
        "pose_updates_per_s_per_client_min": float(rates.min()),
        "console_cpu_per_update_ms": cpu / updates * 1e3,  # the bench process: console and Playwright's client
        "scene_update_cpu_per_update_ms": (posing1 - posing0) / updates * 1e3,
        "console_cpu_fraction": cpu / elapsed,
        "pages_opened_s": opened_s,
    }
