"""The console's HTTP guard: refuse WebSockets from foreign Origins, and tell browsers never to frame the page.

viser 1.1.1 has no such option. Its WebSocket server (``viser/infra/_infra.py``)
calls ``websockets.asyncio.server.serve(..., process_request=viser_http_server)``
while the ``ViserServer`` is being constructed; :func:`guarded_server` wraps
that ``process_request`` for the duration of the construction. The hook is
viser's internal, so the version is pinned (``VISER_VERSION``, pyproject.toml)
and tests/test_console_login.py checks it with a raw WebSocket.

Allowed Origins: ``http(s)://`` + a loopback name (``127.0.0.1``,
``localhost``, ``[::1]``), the served host, this machine's host name, or any
``extra`` origin given, always with the port the console is served on. A
WebSocket without an Origin header, or with another one, gets 403: a browser
always sends Origin, and a web page cannot forge it, so no page on another site
can drive the robot through a console it finds on localhost (cross-site
WebSocket hijacking); DNS rebinding gets the attacker's own name as Origin.
"""

from __future__ import annotations

import http
import socket
import threading
import urllib.parse
from collections.abc import Callable, Iterable
from typing import Any

import viser
import websockets.asyncio.server as ws_server
from websockets.http11 import Request, Response

VISER_VERSION = "1.1.1"  # the version whose process_request hook this wraps (re-check before moving)
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
WILDCARD_HOSTS = ("0.0.0.0", "::", "")
FRAME_HEADERS = {
    "X-Frame-Options": "DENY",
    "Content-Security-Policy": "frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}
_patching = threading.Lock()


def is_loopback(host: str) -> bool:
    return host in LOOPBACK_NAMES or host.startswith("127.")


def allowed_hosts(host: str) -> set[str]:
    """Host names an Origin may carry for a console served on ``host``."""
    names = set(LOOPBACK_NAMES)
    if host not in WILDCARD_HOSTS:
        names.add(host)
    if not is_loopback(host):
        names |= {socket.gethostname(), socket.getfqdn()}
    return {n.lower() for n in names}


def origin_allowed(origin: str | None, hosts: set[str], port: int, extra: frozenset[str]) -> bool:
    """Whether a WebSocket handshake's Origin header is one of ours (see the module docstring)."""
    if not origin:
        return False
    if origin.rstrip("/") in extra:
        return True
    try:
        parts = urllib.parse.urlsplit(origin)
        origin_port = parts.port or {"http": 80, "https": 443}.get(parts.scheme)
    except ValueError:
        return False
    return parts.scheme in ("http", "https") and (parts.hostname or "") in hosts and origin_port == port


def _guard(inner: Callable[..., Response | None] | None, hosts: set[str], extra: frozenset[str]) -> Callable:
    def process_request(connection: ws_server.ServerConnection, request: Request) -> Response | None:
        if request.headers.get("Upgrade", "").lower() == "websocket":
            port = connection.local_address[1]
            if not origin_allowed(request.headers.get("Origin"), hosts, port, extra):
                origin = request.headers.get("Origin")
                return connection.respond(http.HTTPStatus.FORBIDDEN, f"WebSocket from Origin {origin!r} refused\n")
            return None
        response = inner(connection, request) if inner is not None else None
        if response is not None:
            for name, value in FRAME_HEADERS.items():
                response.headers[name] = value
        return response

    return process_request


def guarded_server(host: str, port: int, *, extra_origins: Iterable[str] = (), **kwargs: Any) -> viser.ViserServer:
    """A ViserServer whose WebSocket refuses foreign Origins and whose pages carry :data:`FRAME_HEADERS`."""
    if viser.__version__ != VISER_VERSION:
        raise RuntimeError(f"console/web_guard.py wraps viser {VISER_VERSION}'s internals, found {viser.__version__}")
    hosts = allowed_hosts(host)
    extra = frozenset(o.rstrip("/") for o in extra_origins)
    original = ws_server.serve

    def serve(*args: Any, process_request: Callable | None = None, **kw: Any) -> Any:
        return original(*args, process_request=_guard(process_request, hosts, extra), **kw)

    with _patching:
        ws_server.serve = serve  # type: ignore[assignment, misc]
        try:
            return viser.ViserServer(host=host, port=port, **kwargs)
        finally:
            ws_server.serve = original  # type: ignore[misc]
