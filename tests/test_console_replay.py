"""The console against a replay, in a real browser (Playwright driving Debian chromium): it says REPLAY with the
file's name, and its Play, Pause and Seek reach the replay (an observer session reads the replayed states).
The recording is a real walk, made in this process as ``hexapod scenario ... --record`` makes it."""

from __future__ import annotations

import re
import time

import pytest

from tests.browser import FIRST_LOAD_TIMEOUT_MS, UI_TIMEOUT_MS, http_ok, launch, new_page
from tests.procs import client, free_port, running, wait_until
from tests.recorded import record_walk
from tests.test_console_browser import _text_input

WALK_S = 8.0


def _holds_still(observer, within_s: float = 30.0) -> bool:
    """The replayed time stops (paused: the same state goes out again) within ``within_s``."""

    def still() -> bool:
        t = observer.state["t_s"]
        time.sleep(1.0)
        return observer.state["t_s"] == t and observer.state_age_s < 0.5

    return wait_until(still, within_s) is not None


def test_console_replay_shows_replay_and_its_play_pause_seek_reach_the_replay(tmp_path):
    from playwright.sync_api import sync_playwright

    path = tmp_path / "walk.mcap"
    record_walk(path, WALK_S)
    zenoh_port, web_port = free_port(), free_port()
    url = f"http://127.0.0.1:{web_port}"
    replay_args = ["replay", str(path), "--listen", f"tcp/127.0.0.1:{zenoh_port}", "--paused"]
    console_args = ["console", "--connect", f"tcp/127.0.0.1:{zenoh_port}", "--port", str(web_port)]
    with (
        running(replay_args) as replay,
        client(zenoh_port, operator="observer") as observer,
        running(console_args) as console,
        sync_playwright() as pw,
    ):
        assert observer.wait_for(lambda c: c.online and c.state is not None, 30.0), replay.log()
        assert wait_until(lambda: http_ok(url), 60.0) is not None, console.log()
        browser = launch(pw)
        try:
            page = new_page(browser)
            page.goto(url)
            page.get_by_text("REPLAY").first.wait_for(timeout=FIRST_LOAD_TIMEOUT_MS)
            page.get_by_text(re.compile(r"walk\.mcap.*read-only")).first.wait_for(timeout=UI_TIMEOUT_MS)
            t_paused = observer.state["t_s"]
            page.get_by_role("button", name="Play").click(timeout=UI_TIMEOUT_MS)
            assert observer.wait_for(lambda c: c.state["t_s"] > t_paused + 3.0, 30.0), "Play did not start it"
            page.get_by_role("button", name="Pause").click(timeout=UI_TIMEOUT_MS)
            assert _holds_still(observer), "Pause did not stop it"
            held = observer.state["t_s"]
            field = _text_input(page, "seek to [s]")
            field.fill("0")  # backwards: playing on cannot fake it
            field.press("Enter")
            page.get_by_role("button", name="Seek").click(timeout=UI_TIMEOUT_MS)
            page.get_by_role("button", name="Play").click(timeout=UI_TIMEOUT_MS)
            assert observer.wait_for(lambda c: c.state["t_s"] < held - 1.0, 30.0), (held, observer.state["t_s"])
        finally:
            browser.close()


if __name__ == "__main__":
    pytest.main([__file__, "-n", "0", "-q"])
