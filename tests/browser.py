"""The console tests' browser: Debian chromium through Playwright, software WebGL (SwiftShader)."""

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
SCENE_DPR = 0.25  # the 3D view draws a quarter of the pixels in each direction (viser's ``fixedDpr``)
# viser reads ``fixedDpr`` from the page's query string when it starts; the page's own URL gets it first
_FIXED_DPR = f"""(() => {{
  const url = new URL(window.location.href);
  if (window.top !== window || url.searchParams.has("fixedDpr")) return;
  url.searchParams.set("fixedDpr", "{SCENE_DPR}");
  window.history.replaceState(window.history.state, "", url);
}})();"""


def launch(playwright):
    """A headless chromium; the caller closes it (``browser.close()``)."""
    assert os.path.exists(CHROMIUM), f"{CHROMIUM} is missing: apt-get install -y chromium (make test does it)"
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)


def new_page(browser, viewport: dict | None = None):
    """A page in a fresh context (its own cookies), its 3D view drawn at ``SCENE_DPR``: SwiftShader's cost
    goes with the pixels drawn, and the DOM (text, buttons, layout) is unchanged."""
    context = browser.new_context(viewport=viewport or VIEWPORT)
    context.add_init_script(_FIXED_DPR)
    return context.new_page()


def http_ok(url: str) -> bool:
    """The console's page answers 200."""
    try:
        with urllib.request.urlopen(url, timeout=2) as reply:
            return reply.status == 200
    except OSError:
        return False
