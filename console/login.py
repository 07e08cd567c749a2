"""A tab's login form, the bar that shows who is logged in (with Log out), and the viewer's view-only page.

All on the tab's own ``client.gui``: until a login succeeds the tab has no
control at all; the console builds the operator's controls only afterwards
(viser has no authentication of its own, DESIGN.md 8). Callbacks run on
viser's thread pool and hand the outcome to the console through a callable.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import viser

from console.accounts import Accounts, Login, LoginRefusedError

FAILED_LOGIN_DELAY_S = 1.0  # each refused attempt costs the tab a second: guessing stays slow
PASSWORD_LABEL = "password"


def mask_style(handle: viser.GuiTextHandle) -> str:
    """CSS that shows a text input's characters as dots: viser's text input has no password mode. viser 1.1.1
    labels an input with ``<label for="<element uuid>">`` in the same row (pinned in console/web_guard.py)."""
    row = f'.mantine-Flex-root:has(> div label[for="{handle._impl.uuid}"])'
    return f"<style>{row} input {{ -webkit-text-security: disc; }}</style>"


class LoginForm:
    """User name, password and a Log in button; ``on_login(login)`` runs once a check succeeds."""

    def __init__(self, client: viser.ClientHandle, accounts: Accounts, on_login: Callable[[Login], None],
                 note: str = "") -> None:  # fmt: skip
        self._client, self._accounts, self._on_login = client, accounts, on_login
        gui = client.gui
        heading = "**Log in** to command or watch the robot." + (f"  \n{note}" if note else "")
        self.heading = gui.add_markdown(heading, order=0.1)
        self.name = gui.add_text("user name", "", order=0.2)
        self.password = gui.add_text(PASSWORD_LABEL, "", order=0.3)
        self._mask = gui.add_html(mask_style(self.password), order=0.31)
        self.button = gui.add_button("Log in", icon=viser.Icon.LOGIN, order=0.4)
        self.status = gui.add_markdown("", order=0.5)
        self.button.on_click(self._attempt)
        self._done = False

    def _attempt(self, _: viser.GuiEvent) -> None:
        if self._done:
            return
        name, password = self.name.value, self.password.value
        self.password.value = ""
        try:
            login = self._accounts.login(name, password)
        except LoginRefusedError as err:
            time.sleep(FAILED_LOGIN_DELAY_S)
            self.status.content = f"**login refused:** {err}"
            self._client.add_notification("Login refused", str(err), color="red", auto_close_seconds=5.0)
            return
        self._done = True
        for handle in (self._mask, self.heading, self.name, self.password, self.button, self.status):
            handle.remove()
        self._on_login(login)


def add_session_bar(gui: viser.GuiApi, login: Login, on_logout: Callable[[], None]) -> None:
    """Who is logged in, until when, and a Log out button (above the operator's controls)."""
    remaining_min = max(0.0, login.expires_s - time.monotonic()) / 60.0
    gui.add_markdown(f"logged in as **{login.name}** ({login.role.value}); the session ends in "
                     f"{remaining_min:.0f} min", order=0.6)  # fmt: skip
    gui.add_button("Log out", icon=viser.Icon.LOGOUT, color="gray", order=0.7).on_click(lambda _: on_logout())


def add_viewer_page(gui: viser.GuiApi, login: Login) -> None:
    """A viewer's page: it says the tab is view only (the shared read-outs stay, no control is built)."""
    gui.add_markdown(f"you are **{login.name}**, a **viewer**: **view only**. You can watch the robot; "
                     "commands need an operator login.", order=1)  # fmt: skip
