"""Who may use the console's page, and which tab is logged in as whom.

:class:`ConsoleAccess` says whether tabs log in (a users file) and which
extra Origins may open the page; :func:`check_host` refuses a page beyond
loopback without logins; :class:`TabLogins` asks each tab to log in, builds
its page for the login (the console's operator controls, or the viewer's
notice), and ends logins on Log out or expiry. The console's loop thread is
the only writer of the logins; viser callbacks hand their outcome to it
through ``post``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

from console.accounts import Accounts, Login, Role
from console.login import LoginForm, add_session_bar, add_viewer_page
from console.web_guard import is_loopback


@dataclass(frozen=True, kw_only=True)
class ConsoleAccess:
    """Who may use the page: ``accounts`` (None: no login, loopback only) and extra allowed WebSocket Origins."""

    accounts: Accounts | None = None
    extra_origins: tuple[str, ...] = ()


NO_LOGIN = ConsoleAccess()  # loopback only, no login (the default)


def check_host(host: str, access: ConsoleAccess) -> None:
    """ValueError when the page would be served beyond loopback with no login."""
    if access.accounts is None and not is_loopback(host):
        raise ValueError(
            f"refusing to serve the console on {host} without --users: anyone who reaches the port could drive "
            "the robot. Give a users file (make one with `hexapod console-user`) or serve on 127.0.0.1"
        )


def gateway_problem(sender: str, access: dict[str, Any] | None) -> str | None:
    """Why commands from this console's tabs will be dropped (its Zenoh user is not of role ``console``), or None.
    ``access``: :meth:`RobotClient.access` (None: no authentication, nothing is dropped)."""
    if access is None or access.get("role") == "console":
        return None
    role = access.get("role") or "unknown"
    return (f"this console's Zenoh user {sender!r} has role {role}, not console: the access control drops every "
            "command from its tabs (docs/protocol.md \"Access control\")")  # fmt: skip


Post = Callable[[Callable[[], None]], None]


class TabLogins:
    """Each tab's login. ``open_operator(client, login)`` builds an operator's controls; ``close(client_id)``
    takes them down (stopping the robot and releasing the lease as for a tab that went away)."""

    def __init__(self, accounts: Accounts, post: Post, open_operator: Callable[[viser.ClientHandle, Login], None],
                 close: Callable[[int], None]) -> None:  # fmt: skip
        self._accounts, self._post = accounts, post
        self._open_operator, self._close = open_operator, close
        self._logins: dict[int, tuple[viser.ClientHandle, Login]] = {}

    def ask(self, client: viser.ClientHandle, note: str = "") -> None:
        """Any thread: show the tab the login form (nothing else is built until it succeeds)."""

        def logged_in(login: Login) -> None:
            self._post(lambda: self._logged_in(client, login))

        LoginForm(client, self._accounts, logged_in, note)

    def _logged_in(self, client: viser.ClientHandle, login: Login) -> None:
        self._logins[client.client_id] = (client, login)
        add_session_bar(client.gui, login, lambda: self._post(lambda: self.logout(client.client_id, "logged out")))
        if login.role is Role.VIEWER:
            add_viewer_page(client.gui, login)
        else:
            self._open_operator(client, login)

    def logout(self, client_id: int, reason: str) -> None:
        """Loop thread: end a tab's login (Log out, or the session expired); it is asked to log in again."""
        entry = self._logins.pop(client_id, None)
        if entry is None:
            return
        client = entry[0]
        self._close(client_id)
        client.gui.reset()
        client.add_notification("Logged out", reason, color="blue", auto_close_seconds=6.0)
        self.ask(client, f"({reason})")

    def forget(self, client_id: int) -> None:
        """Loop thread: the tab went away."""
        self._logins.pop(client_id, None)

    def expire(self, now_s: float) -> None:
        """Loop thread: log out every tab whose session has ended."""
        for client_id, (_, login) in list(self._logins.items()):
            if login.expired(now_s):
                self.logout(client_id, "the session expired")
