"""The console with a users file, in a real browser, against a backend that checks Zenoh passwords (over tcp, then
TLS): no control before login, a wrong password refused, an operator who commands as "alice via console", a
viewer told it is view only, Log out and session expiry, foreign WebSocket Origins refused (a raw WebSocket and a
real page on another origin), anti-framing headers. (No console beyond loopback without users: test_cli_service.)"""

from __future__ import annotations

import http.server
import threading
import time
import urllib.request
from pathlib import Path

import pytest
import websockets.exceptions
import websockets.sync.client

from console.accounts import Role, add_account
from tests.browser import FIRST_LOAD_TIMEOUT_MS, UI_TIMEOUT_MS, http_ok, launch, new_page
from tests.procs import free_port, running, wait_online, wait_until
from tests.test_identity import PASSWORDS, _net, _users

WEB_USERS = {"alice": ("alice-web-secret", Role.OPERATOR), "vic": ("vic-web-secret", Role.VIEWER)}


class Rig:
    """Backend (Zenoh users), console (web users, Zenoh user ``console``), an observer, a browser."""

    def __init__(self, transport: str, folder: Path) -> None:
        self.folder = folder
        self.net = _net(transport, folder)
        self.zenoh_users = _users(folder)
        self.web_users = folder / "web-users.txt"
        for name, (password, role) in WEB_USERS.items():
            add_account(self.web_users, name, password, role)
        self.web_port = free_port()
        self.url = f"http://127.0.0.1:{self.web_port}"

    def console_args(self, port: int, *extra: str, zenoh_user: str = "console") -> list[str]:
        args = ["console", "--connect", self.net.endpoint, "--user", zenoh_user, "--port", str(port)]
        args += ["--tls-ca", str(self.net.ca)] if self.net.ca is not None else []
        return [*args, "--users", str(self.web_users), *extra]


@pytest.fixture(scope="module", params=["tcp", "tls"])
def rig(request, tmp_path_factory):
    from playwright.sync_api import sync_playwright

    r = Rig(request.param, tmp_path_factory.mktemp(f"login-{request.param}"))
    env = {"HEXAPOD_PASSWORD": PASSWORDS["console"]}
    with (
        running(["backend", *r.net.listener_args, "--users", str(r.zenoh_users), "--lease-timeout", "3"]) as proc,
        r.net.client("vic") as observer,
        running(r.console_args(r.web_port), env=env) as console,
        sync_playwright() as pw,
    ):
        wait_online(observer, proc)
        assert wait_until(lambda: http_ok(r.url), 60.0) is not None, console.log()
        r.observer, r.console, r.env = observer, console, env
        r.browser = launch(pw)
        r.page = _open(r.browser, r.url)
        yield r
        r.browser.close()


def _open(browser, url: str):
    page = new_page(browser)
    page.goto(url)
    page.get_by_role("button", name="Log in").wait_for(timeout=FIRST_LOAD_TIMEOUT_MS)
    return page


def _text_inputs(page):
    return page.locator("input.mantine-TextInput-input")


def _log_in(page, name: str, password: str) -> None:
    _text_inputs(page).nth(1).fill(name, timeout=UI_TIMEOUT_MS)  # 0 is viser's own server-address field
    _text_inputs(page).nth(2).fill(password, timeout=UI_TIMEOUT_MS)
    page.get_by_role("button", name="Log in").click(timeout=UI_TIMEOUT_MS)


def _no_controls(page) -> None:
    for name in ("E-STOP", "Take control", "Forward (W)", "Push", "Upload point cloud"):
        assert page.get_by_role("button", name=name).count() == 0, name
    assert page.get_by_text("terrain surface").count() == 0  # the shared view toggles are controls too


@pytest.mark.parametrize("rig", ["tcp"], indirect=True)  # the web side only: once is enough
def test_console_login_no_control_before_login_and_a_wrong_password_is_refused(rig):
    page = rig.page
    page.get_by_text("backend: online").first.wait_for(timeout=UI_TIMEOUT_MS)
    _no_controls(page)
    masking = _text_inputs(page).nth(2).evaluate("e => getComputedStyle(e).webkitTextSecurity")
    assert masking == "disc"  # the password shows as dots
    for name, password in (("alice", "wrong-password"), ("mallory", "alice-web-secret")):
        _log_in(page, name, password)
        page.get_by_text("login refused: wrong user name or password").first.wait_for(timeout=UI_TIMEOUT_MS)
        _no_controls(page)
    assert rig.observer.state["lease_holder"] is None


def test_console_login_operator_commands_as_alice_via_console_and_logs_out(rig):
    page = rig.page
    _log_in(page, "alice", "alice-web-secret")
    page.get_by_text("logged in as alice (operator)").first.wait_for(timeout=UI_TIMEOUT_MS)
    since = rig.observer.events_received
    page.get_by_role("button", name="Take control").click(timeout=UI_TIMEOUT_MS)
    assert rig.observer.wait_for(lambda c: c.state["lease_holder"] == "alice via console", 30.0)
    leases = lambda c: [e for e in c.events_after(since) if e["kind"] == "lease"]  # noqa: E731
    assert rig.observer.wait_for(leases, 10.0)  # the event may come a little after the state that shows it
    assert leases(rig.observer)[0]["operator"] == "alice via console", leases(rig.observer)
    page.get_by_text("you hold control").first.wait_for(timeout=UI_TIMEOUT_MS)
    page.get_by_role("button", name="Log out").click(timeout=UI_TIMEOUT_MS)
    page.get_by_role("button", name="Log in").wait_for(timeout=UI_TIMEOUT_MS)
    _no_controls(page)
    assert rig.observer.wait_for(lambda c: c.state["lease_holder"] is None, 10.0)  # released on logout


@pytest.mark.parametrize("rig", ["tcp"], indirect=True)  # the web side only: once is enough
def test_console_login_viewer_gets_a_view_only_page(rig):
    page = rig.page
    _log_in(page, "vic", "vic-web-secret")
    page.get_by_text("view only").first.wait_for(timeout=UI_TIMEOUT_MS)
    page.get_by_text("logged in as vic (viewer)").first.wait_for(timeout=UI_TIMEOUT_MS)
    _no_controls(page)
    page.keyboard.press("x")  # the e-stop hotkey belongs to operators only
    page.keyboard.down("w")
    time.sleep(1.5)
    page.keyboard.up("w")
    state = rig.observer.state
    assert not state["estop"] and state["velocity_request"]["vx_mps"] == 0.0 and state["lease_holder"] is None
    page.get_by_role("button", name="Log out").click(timeout=UI_TIMEOUT_MS)
    page.get_by_role("button", name="Log in").wait_for(timeout=UI_TIMEOUT_MS)


@pytest.mark.parametrize("rig", ["tcp"], indirect=True)  # the web side only: once is enough
def test_console_login_refuses_a_foreign_websocket_origin_and_forbids_framing(rig):
    ws_url = rig.url.replace("http://", "ws://")
    with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
        websockets.sync.client.connect(ws_url, origin="http://evil.example", proxy=None, open_timeout=10)
    assert refused.value.response.status_code == 403
    with pytest.raises(websockets.exceptions.InvalidStatus):
        websockets.sync.client.connect(ws_url, proxy=None, open_timeout=10)  # no Origin at all
    with websockets.sync.client.connect(ws_url, origin=rig.url, proxy=None, open_timeout=10) as own:
        assert own.response.status_code == 101
    with urllib.request.urlopen(rig.url, timeout=10) as reply:
        assert reply.headers["X-Frame-Options"] == "DENY"
        assert reply.headers["Content-Security-Policy"] == "frame-ancestors 'none'"

    # a real page on another origin (another loopback port) tries the console's WebSocket from the browser
    evil_port = free_port()
    evil_page = f"""<html><body><script>
      const ws = new WebSocket("{ws_url}");
      ws.onopen = () => {{ document.title = "opened"; }};
      ws.onerror = () => {{ document.title = "refused"; }};
    </script></body></html>""".encode()

    class Evil(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(evil_page)

        def log_message(self, *args) -> None:
            pass

    server = http.server.HTTPServer(("127.0.0.1", evil_port), Evil)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        page = new_page(rig.browser)
        page.goto(f"http://127.0.0.1:{evil_port}/")
        assert wait_until(lambda: page.title() in ("opened", "refused"), 20.0) is not None
        assert page.title() == "refused"
        page.context.close()
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


@pytest.mark.parametrize("rig", ["tcp"], indirect=True)  # the web side only: once is enough
def test_console_login_session_expires_and_a_console_without_the_gateway_role_says_so(rig):
    port = free_port()
    args = rig.console_args(port, "--session-timeout", "10", zenoh_user="alice")  # an operator, not a gateway
    with running(args, env={"HEXAPOD_PASSWORD": PASSWORDS["alice"]}) as console:
        url = f"http://127.0.0.1:{port}"
        assert wait_until(lambda: http_ok(url), 60.0) is not None, console.log()
        page = _open(rig.browser, url)
        try:
            page.get_by_text("Zenoh user 'alice' has role operator, not console").first.wait_for(timeout=UI_TIMEOUT_MS)
            _log_in(page, "alice", "alice-web-secret")
            page.get_by_role("button", name="E-STOP").wait_for(timeout=UI_TIMEOUT_MS)
            page.get_by_text("the session expired").first.wait_for(timeout=UI_TIMEOUT_MS)
            page.get_by_role("button", name="Log in").wait_for(timeout=UI_TIMEOUT_MS)
            _no_controls(page)
        finally:
            page.context.close()
