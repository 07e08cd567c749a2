"""The console against a replay, in a real browser (Playwright driving Debian chromium): it says REPLAY with the
file's name, and its Play, Pause and Seek reach the replay (an observer session reads the replayed states).
The recordings are real: a walk, made in this process as ``hexapod scenario ... --record`` makes it, and
``hexapod scenario push-recovery --record`` itself."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from backend.wire.link import LinkOptions
from console.app import Console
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


def test_console_replay_of_push_recovery_plots_its_three_dips_and_seeks_to_27_s(tmp_path):
    """``hexapod scenario push-recovery --record pr.mcap`` replayed (at 4x) into the console: the margin plot the
    page is sent dips at each of the three pushes, the harder ones deeper, and
    Seek to 27 s, then Play, replays from 27 s."""
    from playwright.sync_api import sync_playwright

    path, out = tmp_path / "pr.mcap", tmp_path / "pr"
    result = subprocess.run([sys.executable, "-m", "backend.cli", "scenario", "push-recovery", "--out", str(out),
                             "--record", str(path)], capture_output=True, text=True, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stderr
    pushes = json.loads((out / "summary.json").read_text())["pushes"]
    assert len(pushes) == 3
    zenoh_port = free_port()
    replay_args = ["replay", str(path), "--listen", f"tcp/127.0.0.1:{zenoh_port}", "--paused", "--speed", "4"]
    stop = threading.Event()
    with (
        running(replay_args) as replay,
        client(zenoh_port, operator="observer") as observer,
        Console(LinkOptions(connect=(f"tcp/127.0.0.1:{zenoh_port}",)), port=free_port()) as console,
        sync_playwright() as pw,
    ):
        loop = threading.Thread(target=console.run, args=(stop,), name="console-loop")
        loop.start()
        browser = launch(pw)
        try:
            assert observer.wait_for(lambda c: c.online and c.state is not None, 30.0), replay.log()
            page = new_page(browser)
            page.goto(console.url)
            page.get_by_text(re.compile(r"pr\.mcap.*read-only")).first.wait_for(timeout=FIRST_LOAD_TIMEOUT_MS)
            page.get_by_role("button", name="Play").click(timeout=UI_TIMEOUT_MS)
            plotted: dict[float, float] = {}  # simulated time -> the measured margin the page's plot was sent
            end_s = pushes[-1]["t_s"] + 2.0
            deadline = time.monotonic() + 120.0
            while observer.state["t_s"] < end_s and time.monotonic() < deadline:
                t, measured = console.shared.margin_plot.data[:2]
                plotted.update(zip(np.asarray(t).tolist(), np.asarray(measured).tolist(), strict=True))
                time.sleep(0.2)
            times, margins = np.array(sorted(plotted)), np.array([plotted[k] for k in sorted(plotted)])
            lows = []
            for push in pushes:
                during = margins[(times >= push["t_s"]) & (times <= push["t_s"] + 2.0)]
                before = margins[(times >= push["t_s"] - 2.0) & (times < push["t_s"])]
                assert during.size and before.size, (push["t_s"], times.min(), times.max())
                print(f"push {push['force_n']:.0f} N at {push['t_s']:.1f} s: plotted minimum {during.min():.2f} "
                      f"(scenario {push['min_margin']:.2f}), median {np.median(before):.2f} before")  # fmt: skip
                # a dip below the walk's usual level (tripod's own steps dip to ~0.65); the plot is thinned to
                # 400 points a window, so a dip's sharpest sample may be left out
                assert during.min() < np.median(before) - 0.1
                lows.append(float(during.min()))
            assert lows[1] < lows[0] and lows[2] < lows[0]  # the harder pushes (400, 750 N) dip deeper
            page.get_by_role("button", name="Pause").click(timeout=UI_TIMEOUT_MS)
            assert _holds_still(observer), "Pause did not stop it"
            field = _text_input(page, "seek to [s]")
            field.fill("27")
            field.press("Enter")
            page.get_by_role("button", name="Seek").click(timeout=UI_TIMEOUT_MS)
            page.get_by_role("button", name="Play").click(timeout=UI_TIMEOUT_MS)
            assert observer.wait_for(lambda c: 27.0 <= c.state["t_s"] < 29.0, 30.0), observer.state["t_s"]
        finally:
            browser.close()
            stop.set()
            loop.join(10.0)


if __name__ == "__main__":
    pytest.main([__file__, "-n", "0", "-q"])
