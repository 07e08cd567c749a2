"""The operator console in a real browser (Playwright driving Debian chromium) against a real backend.

One backend, one console (``hexapod console``, a subprocess) and one chromium per
file; tests run in file order and share them. An observer session reads the
robot's state over Zenoh and never commands. The screenshot goes to
``out/console-screenshot.png``.
"""

from __future__ import annotations

import math
import re
import threading
import time
from pathlib import Path

import pytest

from console.panels import RESET_CONFIRM_M, RESET_CONFIRM_RAD
from tests.browser import FIRST_LOAD_TIMEOUT_MS, UI_TIMEOUT_MS, http_ok, launch, new_page
from tests.procs import backend, client, free_port, running, wait_online, wait_until

SCREENSHOT = Path(__file__).resolve().parents[1] / "out" / "console-screenshot.png"


class Rig:
    """The backend (restartable), the console process, the observer and the browser."""

    def __init__(self, zenoh_port: int, web_port: int) -> None:
        self.zenoh_port, self.web_port = zenoh_port, web_port
        self.url = f"http://127.0.0.1:{web_port}"
        self._backend_cm = None
        self.backend = None

    def start_backend(self) -> None:
        self._backend_cm = backend(self.zenoh_port, "--lease-timeout", "3")
        self.backend = self._backend_cm.__enter__()

    def stop_backend(self) -> None:
        if self._backend_cm is not None:
            self._backend_cm.__exit__(None, None, None)
            self._backend_cm = None


@pytest.fixture(scope="module")
def rig():
    from playwright.sync_api import sync_playwright

    r = Rig(free_port(), free_port())
    r.start_backend()
    try:
        with (
            client(r.zenoh_port, operator="observer") as observer,
            running(["console", "--connect", f"tcp/127.0.0.1:{r.zenoh_port}", "--port", str(r.web_port)]) as console,
            sync_playwright() as pw,
        ):
            wait_online(observer, r.backend)
            assert wait_until(lambda: http_ok(r.url), 60.0) is not None, console.log()
            browser = launch(pw)  # browser tests must not silently skip: `make test` installs chromium
            r.observer, r.console, r.browser = observer, console, browser
            r.page = _open_page(r)
            yield r
            browser.close()
    finally:
        r.stop_backend()


def _open_page(r: Rig):
    page = new_page(r.browser)
    page.goto(r.url)
    page.get_by_role("button", name="E-STOP").wait_for(timeout=FIRST_LOAD_TIMEOUT_MS)
    page.get_by_text("backend: online").first.wait_for(timeout=UI_TIMEOUT_MS)
    return page


def _operator_id(page) -> str:
    """The tab's name as the backend gives it: the console sends for it as "console-<n> via console"."""
    text = page.get_by_text(re.compile(r"you are console-\d+ via console")).first.inner_text(timeout=UI_TIMEOUT_MS)
    return re.search(r"console-\d+ via console", text).group(0)


def _tab(page, name: str) -> None:
    page.get_by_role("tab", name=name).click(timeout=UI_TIMEOUT_MS)


def _reset(r: Rig) -> None:
    page = r.page
    since = r.observer.events_received
    body = r.observer.state["body"]
    moves = math.hypot(*body["pos_m"][:2]) > RESET_CONFIRM_M or abs(body["rpy_rad"][2]) > RESET_CONFIRM_RAD
    page.get_by_role("button", name="Reset robot").click(timeout=UI_TIMEOUT_MS)
    if moves:  # the robot stands away from the origin: the console asks first
        page.get_by_role("button", name="Reset and move the robot").click(timeout=UI_TIMEOUT_MS)
    # the click may reach the backend late (software WebGL starves the page): wait for the reset itself
    assert r.observer.wait_for(lambda c: any(e["kind"] == "reset" for e in c.events_after(since)), 30.0)
    ok = r.observer.wait_for(lambda c: not c.state["estop"] and abs(c.state["body"]["pos_m"][0]) < 0.02, 15.0)
    assert ok, r.observer.state["body"]
    time.sleep(0.5)


def _point_at(page, button_name: str) -> None:
    """Put the mouse over a button without Playwright's actionability wait.

    ``hover`` waits for the button to be stable over two animation frames, which a
    second page under software WebGL on 2 cores may not paint within 30 s; the
    button's box is enough to aim the mouse.
    """
    button = page.get_by_role("button", name=button_name)
    button.wait_for(state="visible", timeout=UI_TIMEOUT_MS)
    box = button.bounding_box(timeout=UI_TIMEOUT_MS)
    assert box is not None, f"{button_name} has no box"
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)


def _hold(page, button_name: str, seconds: float) -> None:
    _point_at(page, button_name)
    page.mouse.down()
    try:
        time.sleep(seconds)
    finally:
        page.mouse.up()


def test_console_page_shows_the_robot_and_saves_a_screenshot(rig):
    page = rig.page
    page.get_by_text("control is free").first.wait_for(timeout=UI_TIMEOUT_MS)
    page.get_by_text(re.compile(r"sim time \d+\.\d s")).first.wait_for(timeout=UI_TIMEOUT_MS)
    time.sleep(2.0)  # a few pose updates and plot redraws
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOT), timeout=FIRST_LOAD_TIMEOUT_MS)
    print(f"console screenshot: {SCREENSHOT}")
    assert SCREENSHOT.stat().st_size > 20_000


def test_console_gait_picked_in_the_page_reaches_the_backend(rig):
    page = rig.page
    _tab(page, "Gait")
    page.get_by_label("gait").first.click(timeout=UI_TIMEOUT_MS)
    page.get_by_role("option", name=re.compile("^quadruped")).click(timeout=UI_TIMEOUT_MS)
    assert rig.observer.wait_for(lambda c: c.state["operator_gait"] == "quadruped", 10.0)
    assert rig.observer.wait_for(lambda c: c.state["gait"] == "quadruped", 20.0)
    assert rig.observer.state["lease_holder"] == _operator_id(page)
    page.get_by_label("gait").first.click(timeout=UI_TIMEOUT_MS)
    page.get_by_role("option", name=re.compile("^tripod")).click(timeout=UI_TIMEOUT_MS)
    assert rig.observer.wait_for(lambda c: c.state["gait"] == "tripod", 20.0)


def test_console_holding_forward_walks_the_body_forward(rig):
    _reset(rig)
    page = rig.page
    _tab(page, "Drive")
    x0 = rig.observer.state["body"]["pos_m"][0]
    requested = []
    _point_at(page, "Forward (W)")
    page.mouse.down()
    try:
        t_end = time.monotonic() + 8.0
        while time.monotonic() < t_end:
            requested.append(rig.observer.state["velocity_request"]["vx_mps"])
            time.sleep(0.1)
    finally:
        page.mouse.up()
    x1 = rig.observer.state["body"]["pos_m"][0]
    # the hold streamed: the backend held the request through much of the hold. A page rendering in software
    # WebGL on a loaded 2-core machine delays its own 10 Hz hold repeats (its timers starve, measured: 2-7 ticks
    # of a 100 ms interval in 3 s), past the console's 1 s lapse; with a GPU the request is held throughout.
    first = next(i for i, v in enumerate(requested) if v > 0)
    held = [v > 0.1 for v in requested[first:]]
    assert sum(held) >= 0.3 * len(held), requested
    assert x1 - x0 > 0.02, (x0, x1, rig.observer.state["rtf"])
    # released: the console sends zero at once, the robot halts
    assert rig.observer.wait_for(lambda c: c.state["velocity_request"]["vx_mps"] == 0.0, 2.0)


def test_console_keyboard_key_drives(rig):
    page = rig.page
    page.mouse.click(300, 600)  # focus the 3D view, not a GUI input
    page.keyboard.down("w")
    try:
        assert rig.observer.wait_for(lambda c: c.state["velocity_request"]["vx_mps"] > 0.1, 5.0)
    finally:
        page.keyboard.up("w")
    assert rig.observer.wait_for(lambda c: c.state["velocity_request"]["vx_mps"] == 0.0, 3.0)


def test_console_push_dips_the_margin(rig):
    _reset(rig)
    page = rig.page
    _tab(page, "Push")
    since = rig.observer.events_received
    samples, done = [], threading.Event()

    def sample() -> None:  # from before the click: a starved page may apply the push while the click still runs
        while not done.is_set():
            state = rig.observer.state
            samples.append((state["t_s"], state["stability"]["margin"]))
            time.sleep(0.005)

    sampler = threading.Thread(target=sample)
    sampler.start()
    try:
        page.get_by_role("button", name="Push", exact=True).click(timeout=UI_TIMEOUT_MS)
        assert rig.observer.wait_for(lambda c: any(e["kind"] == "push" for e in c.events_after(since)), 30.0)
        t_push = next(e["t_s"] for e in rig.observer.events_after(since) if e["kind"] == "push")
        # 1.5 s of the robot's time, not of the wall's: on a loaded machine the states came 2 s late once
        assert rig.observer.wait_for(lambda c: c.state["t_s"] > t_push + 1.5, 30.0)
    finally:
        done.set()
        sampler.join()
    before = [m for t, m in samples if t < t_push]
    after = [m for t, m in samples if t_push <= t <= t_push + 1.5]
    assert before and after and before[-1] > 0.9 and min(after) < 0.85, (before[-1:], min(after, default=None))


def test_console_corrupt_upload_shows_the_error_and_keeps_the_terrain(rig):
    page = rig.page
    _tab(page, "Terrain")
    before = rig.observer.query("map")
    page.locator("input[type=file]").first.set_input_files(
        files=[{"name": "corrupt.pcd", "mimeType": "application/octet-stream", "buffer": b"\x00garbage\xff" * 100}]
    )
    page.get_by_text("corrupt.pcd refused:").first.wait_for(timeout=UI_TIMEOUT_MS)
    page.get_by_text("the terrain is unchanged").first.wait_for(timeout=UI_TIMEOUT_MS)
    page.get_by_text("Terrain corrupt.pcd refused").first.wait_for(timeout=UI_TIMEOUT_MS)
    assert rig.observer.query("map") == before


def test_console_pcd_upload_replaces_the_terrain(rig):
    assert rig.observer.query("config")["terrain_upload"] is True
    page = rig.page
    _tab(page, "Terrain")
    rows = [f"{x * 0.1:.1f} {y * 0.1:.1f} {0.05 if x > 10 else 0.0}" for x in range(-20, 21) for y in range(-20, 21)]
    header = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
              f"WIDTH {len(rows)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(rows)}\nDATA ascii\n")  # fmt: skip
    pcd = (header + "\n".join(rows)).encode()
    page.locator("input[type=file]").first.set_input_files(
        files=[{"name": "step.pcd", "mimeType": "application/octet-stream", "buffer": pcd}]
    )
    page.get_by_text("Terrain step.pcd loaded").first.wait_for(timeout=60_000)
    assert rig.observer.query("map")["kind"] != "flat"


def test_console_estop_stops_the_robot(rig):
    _reset(rig)
    page = rig.page
    _tab(page, "Drive")
    page.get_by_text("Cruise", exact=True).click(timeout=UI_TIMEOUT_MS)  # open the folder
    cruise = page.get_by_label("cruise on")
    cruise.check(timeout=UI_TIMEOUT_MS)  # streams vx 0.1 m/s until switched off
    try:
        assert rig.observer.wait_for(lambda c: c.state["speed_mps"] > 0.03, 30.0), rig.observer.state["speed_mps"]
        page.get_by_role("button", name="E-STOP").click(timeout=UI_TIMEOUT_MS)
        assert rig.observer.wait_for(lambda c: c.state["estop"], 5.0)
        time.sleep(0.5)
        x0 = rig.observer.state["body"]["pos_m"][0]
        time.sleep(2.0)  # still cruising: the velocity stream is refused while the e-stop holds
        assert abs(rig.observer.state["body"]["pos_m"][0] - x0) < 0.01
        page.get_by_text("E-STOP ENGAGED").first.wait_for(timeout=UI_TIMEOUT_MS)
    finally:
        cruise.uncheck(timeout=UI_TIMEOUT_MS)
    _reset(rig)


def test_console_two_browsers_each_their_own_controls_and_the_one_without_the_lease_is_told(rig):
    a = rig.page
    a.get_by_role("button", name="Take control").click(timeout=UI_TIMEOUT_MS)
    a_id = _operator_id(a)
    assert rig.observer.wait_for(lambda c: c.state["lease_holder"] == a_id, 5.0)
    b = _open_page(rig)
    try:
        b_id = _operator_id(b)
        assert b_id != a_id
        b.get_by_text(f"control is held by {a_id}").first.wait_for(timeout=UI_TIMEOUT_MS)
        _hold(b, "Forward (W)", 1.5)
        b.get_by_text("velocity refused").first.wait_for(timeout=UI_TIMEOUT_MS)
        b.get_by_text(f"control is held by '{a_id}'").first.wait_for(timeout=UI_TIMEOUT_MS)
        assert rig.observer.state["velocity_request"]["vx_mps"] == 0.0
        time.sleep(4.0)  # longer than the 3 s lease timeout: A's console renews A's lease while A is idle
        assert rig.observer.state["lease_holder"] == a_id
        # A drives through its own controls while B watches the same robot
        _hold(a, "Turn left (Q)", 2.0)
        assert rig.observer.state["lease_holder"] == a_id
        refused_b = [e for e in rig.observer.events() if e["kind"] == "refused" and e.get("operator") == b_id]
        assert refused_b and all("held by" in e["message"] for e in refused_b)
    finally:
        b.context.close()


def test_console_survives_a_page_refresh_and_a_backend_restart(rig):
    page = rig.page
    page.reload()
    page.get_by_role("button", name="E-STOP").wait_for(timeout=FIRST_LOAD_TIMEOUT_MS)
    page.get_by_text("backend: online").first.wait_for(timeout=UI_TIMEOUT_MS)
    rig.stop_backend()
    page.get_by_text("backend: OFFLINE").first.wait_for(timeout=UI_TIMEOUT_MS)
    rig.start_backend()
    wait_online(rig.observer, rig.backend)
    page.get_by_text("backend: online").first.wait_for(timeout=60_000)
    assert rig.observer.wait_for(lambda c: c.state["t_s"] < 30.0, 10.0)  # the new backend's clock
    _tab(page, "Drive")
    _point_at(page, "Forward (W)")
    page.mouse.down()
    try:
        assert rig.observer.wait_for(lambda c: c.state["velocity_request"]["vx_mps"] > 0.1, 10.0)
    finally:
        page.mouse.up()
    assert rig.console.proc.poll() is None


# --- real scans (../shared/lidar/): after the restart above, on its fresh backend ---------------------

LIDAR_DIR = Path(__file__).resolve().parents[2] / "shared" / "lidar"
REAL_SCANS = sorted(p.name for p in LIDAR_DIR.glob("*") if p.suffix != ".md") if LIDAR_DIR.is_dir() else []
STANDABLE_SCANS = {"octomap_scan.xyz"}  # as tests/test_real_terrain.py
LOAD_TIMEOUT_MS = 120_000


def _upload(page, name: str, data: bytes) -> None:
    page.locator("input[type=file]").first.set_input_files(
        files=[{"name": name, "mimeType": "application/octet-stream", "buffer": data}]
    )


def _text_input(page, label: str):
    """viser's text input beside its label (its <label for> does not name the input, so get_by_label misses)."""
    return page.locator(
        f"xpath=//label[normalize-space(text())='{label}']/ancestor::div[contains(@class, 'mantine-Flex-root')][1]"
        "//input"
    ).first


def _near(state: dict, x: float, y: float, tol_m: float = 0.08) -> bool:
    body = state["body"]["pos_m"]
    return abs(body[0] - x) < tol_m and abs(body[1] - y) < tol_m


@pytest.mark.skipif(not REAL_SCANS, reason=f"the real point clouds are not at {LIDAR_DIR}")
def test_console_every_real_scan_uploads_and_shows_its_world_or_why_not(rig):
    page = rig.page
    page.mouse.up()
    _tab(page, "Terrain")
    for name in [n for n in REAL_SCANS if n not in STANDABLE_SCANS] + sorted(STANDABLE_SCANS):
        before = rig.observer.query("map").get("name")
        _upload(page, name, (LIDAR_DIR / name).read_bytes())
        if name in STANDABLE_SCANS:
            page.get_by_text(f"Terrain {name} loaded").first.wait_for(timeout=LOAD_TIMEOUT_MS)
            page.get_by_text("robot at x").first.wait_for(timeout=UI_TIMEOUT_MS)
            new_map = rig.observer.query("map")
            assert new_map["name"] == name and new_map["start_poses"] and new_map["overview"]["points_count"] > 0
            best = new_map["start_poses"][0]
            assert rig.observer.wait_for(lambda c, b=best: _near(c.state, b["x_m"], b["y_m"]), 10.0)
            page.get_by_text("#1 x").first.wait_for(state="attached", timeout=UI_TIMEOUT_MS)  # the pose list
        else:
            page.get_by_text(f"{name} refused:").first.wait_for(timeout=LOAD_TIMEOUT_MS)
            page.get_by_text("no place to stand").first.wait_for(timeout=UI_TIMEOUT_MS)
            page.get_by_text("the overview is drawn").first.wait_for(timeout=UI_TIMEOUT_MS)
            assert rig.observer.query("map").get("name") == before  # the world stays as it was


@pytest.mark.skipif(not REAL_SCANS, reason=f"the real point clouds are not at {LIDAR_DIR}")
def test_console_typed_start_pose_and_region_reload_the_scan(rig):
    page = rig.page
    _tab(page, "Terrain")
    terrain_map = rig.observer.query("map")
    assert terrain_map.get("name") == "octomap_scan.xyz"  # the previous test's last load
    second = terrain_map["start_poses"][1]
    field = _text_input(page, "start x, y [m], yaw [deg]")
    field.fill(f"{second['x_m']:.2f}, {second['y_m']:.2f}, {math.degrees(second['yaw_rad']):.0f}")
    field.press("Enter")
    page.get_by_role("button", name="Stand here").click(timeout=UI_TIMEOUT_MS)
    stood = rig.observer.wait_for(lambda c: _near(c.state, second["x_m"], second["y_m"]), LOAD_TIMEOUT_MS / 1000)
    assert stood, rig.observer.state["body"]
    x0, x1, y0, y1 = terrain_map["roi_m"]
    moved = (x0 + 1.0, x1 + 1.0, y0, y1)
    roi_field = _text_input(page, "ROI x0, x1, y0, y1 [m]")
    roi_field.fill(", ".join(f"{v:.1f}" for v in moved))
    roi_field.press("Enter")
    page.get_by_role("button", name="Load region").click(timeout=UI_TIMEOUT_MS)
    wanted = [round(v, 1) for v in moved]
    roi_now = lambda c: [round(v, 1) for v in c.query("map")["roi_m"]]  # noqa: E731
    assert rig.observer.wait_for(lambda c: roi_now(c) == wanted, LOAD_TIMEOUT_MS / 1000), roi_now(rig.observer)
    # garbage typed in: one line, nothing sent
    field.fill("here please")
    field.press("Enter")
    page.get_by_role("button", name="Stand here").click(timeout=UI_TIMEOUT_MS)
    page.get_by_text("not sent: start x, y, yaw needs 3 numbers").first.wait_for(timeout=UI_TIMEOUT_MS)


@pytest.mark.skipif(not REAL_SCANS, reason=f"the real point clouds are not at {LIDAR_DIR}")
def test_console_a_click_on_the_terrain_picks_the_start(rig):
    page = rig.page
    _tab(page, "Terrain")
    field = _text_input(page, "start x, y [m], yaw [deg]")
    field.fill("0, 0, 90")
    field.press("Enter")
    page.get_by_role("button", name="Pick on terrain").click(timeout=UI_TIMEOUT_MS)
    page.get_by_text("click on the terrain to place the start").first.wait_for(timeout=UI_TIMEOUT_MS)
    canvas = page.locator("canvas").first.bounding_box()
    page.mouse.click(canvas["x"] + 0.5 * canvas["width"], canvas["y"] + 0.6 * canvas["height"])
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and field.input_value() == "0, 0, 90":
        time.sleep(0.2)
    value = field.input_value()
    x, y, yaw = (float(v) for v in value.split(","))
    assert value != "0, 0, 90" and yaw == 90.0, value
    assert math.isfinite(x) and math.isfinite(y)
