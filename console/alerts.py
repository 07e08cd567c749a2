"""What the page shows over the 3D view: the link banner, the e-stop frame, and the key-release hook.

Pure text (no viser): the console puts :func:`overlay_html` into one server-level
``add_html`` element whose ``position: fixed`` children sit over the 3D view
whatever the panel shows, and :data:`KEY_RELEASE_HTML` into each tab.

The link is *offline* when the backend's liveliness token is gone and *stale*
when its last state is older than :data:`STALE_AFTER_S`; either way the console
stops driving and says why (:func:`link_problem`).

viser 1.1's hotkeys fire on key-down only. :data:`KEY_RELEASE_HTML` installs one
``keyup`` listener in the page (an ``<img onerror>``: viser renders its HTML with
``innerHTML``, where a ``<script>`` would not run) that answers the release of a
drive key K with a synthetic key-down of ``RELEASE_MODIFIER`` + K, a hotkey the
console registers as "release K". Losing focus releases every drive key.
"""

from __future__ import annotations

import html
from typing import Any

STALE_AFTER_S = 0.5  # state older than this: the link is stale (the backend publishes at 50 Hz)
DRIVE_KEYS = "WASDQE"
RELEASE_MODIFIER = "alt+shift"

_RELEASE_JS = (
    "if(!window.__hexapodKeyup){window.__hexapodKeyup=1;"
    "var r=function(k){document.documentElement.dispatchEvent(new KeyboardEvent('keydown',"
    "{key:k,code:'Key'+k,altKey:true,shiftKey:true,bubbles:true}));};"
    f"window.addEventListener('keyup',function(e){{var k=(e.key||'').toUpperCase();"
    f"if(k.length==1&&'{DRIVE_KEYS}'.indexOf(k)>=0&&!e.altKey)r(k);}});"
    f"window.addEventListener('blur',function(){{'{DRIVE_KEYS}'.split('').forEach(r);}});}}"
)
KEY_RELEASE_HTML = f'<img src="data:," alt="" style="display:none" onerror="{_RELEASE_JS}">'

_BANNER_STYLE = (
    "position:fixed;top:10px;left:50%;transform:translateX(-50%);z-index:10000;pointer-events:none;"
    "padding:8px 18px;border-radius:6px;font:bold 16px sans-serif;color:#fff;box-shadow:0 2px 8px #0006;"
    "max-width:60vw;text-align:center;"
)
_FRAME_STYLE = "position:fixed;inset:0;z-index:9999;pointer-events:none;border:8px solid #d32f2f;box-sizing:border-box;"


def link_problem(online: bool, state: dict[str, Any] | None, age_s: float) -> str | None:
    """Why the console cannot trust the robot's picture now, or None when the link is good."""
    if not online:
        return "backend: OFFLINE (no liveliness token; the console reconnects when it is back)"
    if state is None:
        return "backend: online, waiting for its first state"
    if age_s > STALE_AFTER_S:
        return f"backend: NOT RESPONDING (no state for {age_s:.1f} s)"
    return None


def overlay_html(problem: str | None, estop: bool) -> str:
    """The banner (link first, then e-stop) and the e-stop's red frame; empty when all is well."""
    parts = []
    if estop and problem is None:
        parts.append(f'<div style="{_FRAME_STYLE}"></div>')
        parts.append(f'<div class="hexapod-banner" style="{_BANNER_STYLE}background:#d32f2f">'
                     "E-STOP ENGAGED: motion frozen; Reset robot clears it</div>")  # fmt: skip
    if problem is not None:
        parts.append(f'<div class="hexapod-banner" style="{_BANNER_STYLE}background:#455a64">'
                     f"{html.escape(problem)}; driving is disabled</div>")  # fmt: skip
    return "".join(parts)
