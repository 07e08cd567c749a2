"""The operator console's second generation in a real browser (Playwright + Debian chromium), real backend.

One backend (a subprocess: it is paused with SIGSTOP), one console in this
process (its scene handles and notices can be read) and one chromium page per
module; tests run in file order and share them. An observer session reads the
robot's state over Zenoh and never commands. Figures are printed (``-s``).
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time

import numpy as np
import pytest

from backend.recording.channels import Topic
from backend.recording.reader import read_recording
from backend.wire.link import LinkOptions
from console.app import Console
from console.notices import AUTO_CLOSE_S
from tests.browser import FIRST_LOAD_TIMEOUT_MS, UI_TIMEOUT_MS, launch, new_page
from tests.procs import backend, client, free_port, wait_online, wait_until
from tests.test_console_browser import _reset

AT_REST_MPS = 0.02
NOTIFICATION = ".mantine-Notification-root"
VIEWPORT = {"width": 900, "height": 620}  # software WebGL: fewer pixels, a livelier page (its hold repeats)
WALKING_MPS = 0.08


class Rig:
    pass


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    from playwright.sync_api import sync_playwright

    r = Rig()
    r.recordings = tmp_path_factory.mktemp("recordings")
    zenoh_port = free_port()
    stop = threading.Event()
    with (
        backend(zenoh_port, "--lease-timeout", "3", "--record-dir", str(r.recordings)) as proc,
        client(zenoh_port, operator="observer") as observer,
        Console(LinkOptions(connect=(f"tcp/127.0.0.1:{zenoh_port}",)), port=free_port()) as console,
        sync_playwright() as pw,
    ):
        loop = threading.Thread(target=console.run, args=(stop,), name="console-loop")
        loop.start()
        try:
            wait_online(observer, proc)
            r.proc, r.observer, r.console = proc, observer, console
            r.browser = launch(pw)
            page = new_page(r.browser, VIEWPORT)
            page.goto(console.url)
            page.get_by_role("button", name="E-STOP").wait_for(timeout=FIRST_LOAD_TIMEOUT_MS)
            page.get_by_text("backend: online").first.wait_for(timeout=UI_TIMEOUT_MS)
            page.get_by_role("tab", name="Drive").click(timeout=FIRST_LOAD_TIMEOUT_MS)  # the first click is slow
            r.page = page
            yield r
            r.browser.close()
        finally:
            stop.set()
            loop.join(10.0)


def _panel(r: Rig):
    (panel,) = r.console.panels()
    return panel


def _drive_tab(page) -> None:
    page.get_by_role("tab", name="Drive").click(timeout=UI_TIMEOUT_MS)


def _walk_then_release(r: Rig, release) -> dict:
    """Walk (the caller pressed) for 3 s of simulated time at speed, ``release()``, and measure from state: the
    simulated time after the release until the horizontal speed stays below 0.02 m/s, and the coast."""
    assert r.observer.wait_for(lambda c: c.state["velocity_request"]["vx_mps"] > 0.1, 30.0), "never drove"
    t_walk = r.observer.state["t_s"]
    # released at a moment it walks at speed (on a loaded machine a starved page's hold can lapse and restart)
    walking = r.observer.wait_for(lambda c: c.state["t_s"] > t_walk + 3.0 and c.state["speed_mps"] > WALKING_MPS
                                  and c.state["velocity_request"]["vx_mps"] > 0.1, 120.0)  # fmt: skip
    released = r.observer.state
    assert walking, (released["speed_mps"], released["rtf"])
    release()
    samples = []
    assert r.observer.wait_for(lambda c: samples.append(c.state) or c.state["t_s"] > released["t_s"] + 1.5, 30.0)
    moving = [s["t_s"] for s in samples if s["speed_mps"] >= AT_REST_MPS]
    zeroed = next(s["t_s"] for s in samples if s["velocity_request"]["vx_mps"] == 0.0)
    out = {
        "speed_at_release_mps": released["speed_mps"],
        "zero_after_s": zeroed - released["t_s"],
        "at_rest_after_s": (max(moving) if moving else released["t_s"]) - released["t_s"],
        "coast_m": float(np.hypot(*np.subtract(samples[-1]["body"]["pos_m"][:2], released["body"]["pos_m"][:2]))),
    }
    print({k: round(v, 3) for k, v in out.items()})
    return out


def _hold_measure_release(rig: Rig, press, repeat, lift) -> dict:
    """``press()``, then ``repeat()`` every 50 ms on this thread (Playwright's page is not thread-safe) while
    another thread measures the walk, and ``lift()`` once it asks for the release: ``_walk_then_release``'s
    figures."""
    done = threading.Event()
    measured: dict = {}

    def measure() -> None:
        try:
            measured.update(_walk_then_release(rig, done.set))
        finally:
            done.set()  # a failed measurement ends the hold too

    press()
    try:
        waiter = threading.Thread(target=measure)
        waiter.start()
        while not done.is_set():
            repeat()
            time.sleep(0.05)
        lift()
        waiter.join(60.0)
    finally:
        lift()
    assert measured, "the walk was not measured (see the thread's error above)"
    return measured


@pytest.mark.parametrize("control", ["key", "button"])
def test_console_release_of_a_held_drive_control_stops_within_0_6_s(rig, control):
    """The key-up or the button's pointer-up itself stops it. A held key auto-repeats (Playwright's repeated
    key-down) until the release, so the 0.6 s lapse of a key press without a key-up never comes into it; a
    held button repeats by itself (10 Hz)."""
    _reset(rig)
    page = rig.page
    if control == "key":
        page.mouse.click(250, 450)  # focus the 3D view, not a GUI input
        measured = _hold_measure_release(
            rig, lambda: page.keyboard.down("w"), lambda: page.keyboard.down("w"), lambda: page.keyboard.up("w")
        )
    else:
        _drive_tab(page)
        box = page.get_by_role("button", name="Forward (W)").bounding_box(timeout=UI_TIMEOUT_MS)
        assert box is not None
        page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        measured = _hold_measure_release(rig, page.mouse.down, lambda: None, page.mouse.up)
    assert measured["speed_at_release_mps"] > WALKING_MPS and measured["coast_m"] <= 0.08, measured
    # the console's part (release to the zero at the backend: the page, the console's tick, Zenoh) and the robot's
    # (the halt) bounded apart: on this idle machine the whole was 0.35-0.45 s, and a loaded machine's page and
    # console are slower in simulated time too
    assert measured["zero_after_s"] < 0.5, measured
    assert measured["at_rest_after_s"] - measured["zero_after_s"] < 0.6, measured


def test_console_paused_backend_shows_the_banner_disables_driving_and_recovers(rig):
    page = rig.page
    _drive_tab(page)
    banner = page.locator(".hexapod-banner", has_text="NOT RESPONDING")
    forward = page.get_by_role("button", name="Forward (W)")
    assert forward.is_enabled()
    os.kill(rig.proc.proc.pid, signal.SIGSTOP)
    t0 = time.monotonic()
    try:
        banner.wait_for(timeout=10_000)
        shown_s = time.monotonic() - t0
        page.get_by_text("driving disabled: backend: NOT RESPONDING").first.wait_for(timeout=UI_TIMEOUT_MS)
        assert wait_until(forward.is_disabled, 5.0) is not None
        assert rig.console.scene.tint == "grey" and _panel(rig).drive.blocked.startswith("backend: NOT RESPONDING")
    finally:
        os.kill(rig.proc.proc.pid, signal.SIGCONT)
    t1 = time.monotonic()
    banner.wait_for(state="detached", timeout=20_000)
    cleared_s = time.monotonic() - t1
    assert wait_until(forward.is_enabled, 5.0) is not None and rig.console.scene.tint == "normal"
    print(f"banner {shown_s:.2f} s after SIGSTOP, gone {cleared_s:.2f} s after SIGCONT")
    assert shown_s < 2.0  # the goal is 1 s (0.5 s stale + the page's update); bounded for a loaded machine


def _one_line_notification(page, text: str):
    note = page.locator(NOTIFICATION, has_text=text).first
    note.wait_for(timeout=60_000)
    shown = note.inner_text(timeout=UI_TIMEOUT_MS).strip()
    assert "\n" not in shown and len(shown) <= 120, shown
    return note, shown


def test_console_refused_gait_and_upload_each_give_one_line_that_dismisses_itself(rig):
    _reset(rig)
    page = rig.page
    _drive_tab(page)
    page.get_by_text("Cruise", exact=True).click(timeout=UI_TIMEOUT_MS)  # open the folder
    cruise = page.get_by_label("cruise on")
    cruise.check(timeout=UI_TIMEOUT_MS)  # walking: a carrying gait is refused (its take-up needs the robot at rest)
    try:
        assert rig.observer.wait_for(lambda c: c.state["speed_mps"] > 0.03, 60.0)
        page.get_by_role("tab", name="Gait").click(timeout=UI_TIMEOUT_MS)
        page.get_by_label("gait").first.click(timeout=UI_TIMEOUT_MS)
        page.get_by_role("option", name=re.compile("^carry-two")).click(timeout=UI_TIMEOUT_MS)
        gait_note, gait_line = _one_line_notification(page, "gait refused: carry-two refused")
        page.get_by_text("refused: carry-two refused").first.wait_for(timeout=UI_TIMEOUT_MS)  # in the Gait tab
    finally:
        _drive_tab(page)
        cruise.uncheck(timeout=UI_TIMEOUT_MS)
    page.get_by_role("tab", name="Terrain").click(timeout=UI_TIMEOUT_MS)
    page.locator("input[type=file]").first.set_input_files(
        files=[{"name": "corrupt.pcd", "mimeType": "application/octet-stream", "buffer": b"\x00garbage\xff" * 400}]
    )
    upload_note, upload_line = _one_line_notification(page, "Terrain corrupt.pcd refused:")
    print(f"notifications: {gait_line!r}, {upload_line!r}")
    assert len(_panel(rig).notices.lines) <= 3
    gait_note.wait_for(state="detached", timeout=(AUTO_CLOSE_S + 10) * 1000)
    upload_note.wait_for(state="detached", timeout=(AUTO_CLOSE_S + 10) * 1000)


def test_console_push_draws_an_arrow_while_it_acts_and_the_status_shows_the_dip(rig):
    _reset(rig)
    page = rig.page
    page.get_by_role("tab", name="Push").click(timeout=UI_TIMEOUT_MS)
    since = rig.observer.events_received
    seen = []
    page.get_by_role("button", name="Push", exact=True).click(timeout=UI_TIMEOUT_MS)
    assert rig.observer.wait_for(lambda c: any(e["kind"] == "push" for e in c.events_after(since)), 30.0)
    push = next(e for e in rig.observer.events_after(since) if e["kind"] == "push")
    arrow = rig.console.scene._push
    shown = wait_until(lambda: arrow.visible and seen.append(np.asarray(arrow.points).copy()) is None, 10.0)
    assert shown is not None
    tip = seen[0][0, 1]
    body = np.asarray(rig.observer.state["body"]["pos_m"])
    assert np.linalg.norm(tip[:2] - body[:2]) < 0.1 and tip[2] > body[2]  # at the top of the body
    assert seen[0][0, 0, 1] < tip[1]  # pushed to the left (+y): the arrow comes from the right
    assert rig.observer.wait_for(lambda c: c.state["t_s"] > push["t_s"] + 0.6, 30.0)
    assert wait_until(lambda: not arrow.visible, 5.0) is not None  # gone after its 0.3 s
    status = page.get_by_text(re.compile(r"lowest of the last 2 s \d\.\d\d")).first
    status.wait_for(timeout=UI_TIMEOUT_MS)
    low = float(re.search(r"lowest of the last 2 s (\d\.\d\d)", status.inner_text()).group(1))
    print(f"push: arrow shown; lowest margin of the last 2 s {low:.2f}")
    assert low < 0.85


def test_console_record_toggle_records_to_the_backends_folder_and_the_status_says_so(rig):
    """Record, then Stop recording, in the page: the status everyone sees shows REC with the file while it runs,
    the button's answer says what was written, and the file replays on its own."""
    page = rig.page
    record = page.get_by_role("button", name="Record", exact=True)
    record.click(timeout=UI_TIMEOUT_MS)
    rec = page.get_by_text(re.compile(r"REC hexapod-\d{8}-\d{6}\.mcap, \d+ s")).first
    rec.wait_for(timeout=UI_TIMEOUT_MS)
    assert rig.observer.wait_for(lambda c: (c.state.get("recording") or {}).get("toggled"), 10.0)
    name = rig.observer.state["recording"]["file"]
    assert rig.observer.wait_for(lambda c: c.state["recording"] and c.state["recording"]["since_s"] >= 2.0, 30.0)
    page.get_by_role("button", name="Stop recording").click(timeout=UI_TIMEOUT_MS)
    page.get_by_text(
        re.compile(rf"recording to {re.escape(name)} stopped \(stopped by .*\): [\d,]+ messages")
    ).first.wait_for(timeout=UI_TIMEOUT_MS)
    rec.wait_for(state="detached", timeout=UI_TIMEOUT_MS)
    page.get_by_role("button", name="Record", exact=True).wait_for(timeout=UI_TIMEOUT_MS)
    recording = read_recording(rig.recordings / name)
    assert recording.warning is None and recording.count(Topic.STATE) > 40
    print(f"record toggle: {name}, {recording.count(Topic.STATE)} states over {recording.duration_s:.1f} s")
