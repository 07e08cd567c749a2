"""The console tests' browser: Debian chromium through Playwright, software WebGL, frames paced.

viser's page draws its 3D scene on every animation frame, so an idle page asks
chromium's GPU process (SwiftShader on these machines) for 60 frames a second:
0.7-1.1 of a core per open page, taken from the backend and the other test
worker (docs/performance.md). A page opened here gets ``requestAnimationFrame``
paced to ``PACED_FPS``: the scene, the plots and the panels still update, only
less often. Playwright's own frame waits run in its isolated world and are not
paced.
"""

from __future__ import annotations

import os
import urllib.request

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]  # fmt: skip
FIRST_LOAD_TIMEOUT_MS = 120_000  # software WebGL on a loaded 2-core machine
UI_TIMEOUT_MS = 30_000
VIEWPORT = {"width": 1100, "height": 760}  # software WebGL: fewer pixels, a livelier page
PACED_FPS = 4

_PACE_FRAMES = """(() => {
  const period = 1000 / PACED_FPS_HERE;
  let next = 0;
  window.requestAnimationFrame = (callback) => {
    const now = performance.now();
    next = Math.max(now, next + period);
    return window.setTimeout(() => callback(performance.now()), next - now);
  };
  window.cancelAnimationFrame = (id) => window.clearTimeout(id);
})();""".replace("PACED_FPS_HERE", str(PACED_FPS))


def launch(playwright):
    """A headless chromium; the caller closes it (``browser.close()``)."""
    assert os.path.exists(CHROMIUM), f"{CHROMIUM} is missing: apt-get install -y chromium (make test does it)"
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)


def new_page(browser, viewport: dict | None = None):
    """A page in a fresh context (its own cookies) whose animation frames are paced to ``PACED_FPS``."""
    context = browser.new_context(viewport=viewport or VIEWPORT)
    context.add_init_script(_PACE_FRAMES)
    return context.new_page()


def http_ok(url: str) -> bool:
    """The console's page answers 200."""
    try:
        with urllib.request.urlopen(url, timeout=2) as reply:
            return reply.status == 200
    except OSError:
        return False
