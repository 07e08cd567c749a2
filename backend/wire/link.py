"""Zenoh session settings shared by the backend, the console, the teleop terminal and the router.

One :class:`LinkOptions` per process, built from the command line; :func:`zenoh_config`
turns it into a ``zenoh.Config``. Defaults are safe: loopback only, multicast
scouting off. Security options (DESIGN.md 7, docs/protocol.md "Security"):
user/password authentication, a default-deny access-control list by role and
name (:mod:`backend.service.acl`), TLS.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass
from pathlib import Path

import zenoh

from backend.service.acl import ROLES, access_control
from backend.wire.protocol import PROTOCOL_VERSION, check_name, encode

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
MODES = ("peer", "client", "router")
PASSWORD_ENV = "HEXAPOD_PASSWORD"


@dataclass(frozen=True, kw_only=True)
class LinkOptions:
    """How a process joins the Zenoh network."""

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Path | None = None
    user: str | None = None  # this process's credentials (client side of usrpwd authentication)
    password: str | None = None
    users_file: Path | None = None  # listener side: "name:password:role" lines (roles: backend.service.acl.ROLES)
    tls_ca: Path | None = None  # root certificate that signs the listener's certificate
    tls_cert: Path | None = None  # listener's certificate and key
    tls_key: Path | None = None
    # client mode: how long zenoh.open keeps trying its --connect endpoints (None: zenoh's default, fail at once)
    connect_timeout_s: float | None = None
    max_message_bytes: int | None = None  # larger messages are dropped while they arrive (None: zenoh's 1 GiB)
    stamp_arrivals: bool = False  # zenoh timestamps every sample that arrives without one (its arrival time)
    # (key expression, Hz): zenoh drops puts on that key arriving faster from one remote session, before Python
    ingress_rate_limits: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for endpoint in (*self.listen, *self.connect):
            if "/" not in endpoint:
                raise ValueError(f"endpoint must look like tcp/127.0.0.1:{DEFAULT_PORT}, got {endpoint!r}")
        if (self.user is None) != (self.password is None):
            raise ValueError("give both a user and a password, or neither")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("a TLS listener needs both --tls-cert and --tls-key")
        for path in (self.config_file, self.users_file, self.tls_ca, self.tls_cert, self.tls_key):
            if path is not None and not Path(path).is_file():
                raise ValueError(f"no such file: {path}")
        if self.mode == "client" and not self.connect:
            raise ValueError("client mode needs --connect ENDPOINT")


def add_link_arguments(parser: argparse.ArgumentParser, *, listener: bool) -> None:
    """The Zenoh options of every hexapod command that opens a session."""
    group = parser.add_argument_group("zenoh")
    group.add_argument("--mode", choices=MODES, default="peer", help="zenoh session mode (default peer)")
    group.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447")
    group.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/10.0.0.2:7447")
    group.add_argument("--config", type=Path, default=None, metavar="FILE", help="a zenoh JSON5 config file")
    group.add_argument("--user", default=None, help=f"user name for authentication (password from ${PASSWORD_ENV})")
    group.add_argument("--tls-ca", type=Path, default=None, metavar="PEM", help="CA certificate to trust (TLS)")
    if listener:
        group.add_argument(
            "--users", type=Path, default=None, metavar="FILE", help="require authentication: name:password:role lines"
        )
        group.add_argument("--tls-cert", type=Path, default=None, metavar="PEM", help="certificate of a tls/ listener")
        group.add_argument("--tls-key", type=Path, default=None, metavar="PEM", help="private key of a tls/ listener")


def link_options(
    args: argparse.Namespace, *, default_listen: tuple[str, ...] = (), connect_timeout_s: float | None = None
) -> LinkOptions:
    """LinkOptions from parsed arguments (see :func:`add_link_arguments`)."""
    password = os.environ.get(PASSWORD_ENV) if args.user is not None else None
    if args.user is not None and password is None:
        raise ValueError(f"--user {args.user} needs the password in ${PASSWORD_ENV}")
    listen = tuple(args.listen) or (default_listen if not args.connect and args.mode != "client" else ())
    return LinkOptions(
        mode=args.mode,
        listen=listen,
        connect=tuple(args.connect),
        config_file=args.config,
        user=args.user,
        password=password,
        users_file=getattr(args, "users", None),
        tls_ca=args.tls_ca,
        tls_cert=getattr(args, "tls_cert", None),
        tls_key=getattr(args, "tls_key", None),
        connect_timeout_s=connect_timeout_s,
    )


def read_users(path: Path) -> dict[str, tuple[str, str]]:
    """name -> (password, role) from ``name:password:role`` lines; '#' starts a comment."""
    users: dict[str, tuple[str, str]] = {}
    for number, raw in enumerate(Path(path).read_text().splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split(":")
        if len(parts) != 3 or not all(parts):
            raise ValueError(f"{path}:{number}: expected name:password:role")
        name, password, role = parts
        if role not in ROLES:
            raise ValueError(f"{path}:{number}: role must be one of {', '.join(ROLES)}, got {role!r}")
        try:
            check_name(name)
        except ValueError as err:
            raise ValueError(f"{path}:{number}: {err}") from None
        users[name] = (password, role)
    if not users:
        raise ValueError(f"{path}: no users")
    return users


def _json(value: object) -> str:
    return json.dumps(value)


def zenoh_config(options: LinkOptions, *, runtime_dir: Path | None = None) -> zenoh.Config:
    """A zenoh.Config for these options. ``runtime_dir`` holds the generated credentials file."""
    config = zenoh.Config.from_file(str(options.config_file)) if options.config_file else zenoh.Config()
    config.insert_json5("mode", _json(options.mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    # Peers learning each other's addresses by gossip may link up directly and bypass a router (and its ACL).
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", _json(list(options.listen)))
    config.insert_json5("connect/endpoints", _json(list(options.connect)))
    if options.connect_timeout_s is not None and options.mode == "client":
        config.insert_json5("connect/timeout_ms", str(round(options.connect_timeout_s * 1000)))
    if options.ingress_rate_limits:
        rules = [{"key_expr": key, "freq": float(hz)} for key, hz in options.ingress_rate_limits]
        config.insert_json5("downsampling", _json([{"flows": ["ingress"], "messages": ["put"], "rules": rules}]))
    if options.stamp_arrivals:
        config.insert_json5("timestamping/enabled", "true")
    if options.max_message_bytes is not None:
        config.insert_json5("transport/link/rx/max_message_size", str(int(options.max_message_bytes)))
    if options.user is not None:
        config.insert_json5("transport/auth/usrpwd/user", _json(options.user))
        config.insert_json5("transport/auth/usrpwd/password", _json(options.password))
    if options.users_file is not None:
        _require_auth(config, options, runtime_dir)
    if options.tls_ca is not None:
        config.insert_json5("transport/link/tls/root_ca_certificate", _json(str(options.tls_ca)))
    if options.tls_cert is not None:
        config.insert_json5("transport/link/tls/listen_certificate", _json(str(options.tls_cert)))
        config.insert_json5("transport/link/tls/listen_private_key", _json(str(options.tls_key)))
    return config


def open_session(options: LinkOptions, *, runtime_dir: Path | None = None) -> zenoh.Session:
    """``zenoh.open`` for these options; ConnectionError that says what to check when it cannot connect."""
    config = zenoh_config(options, runtime_dir=runtime_dir)
    try:
        return zenoh.open(config)
    except zenoh.ZError as err:
        where = ", ".join(options.connect or options.listen) or "the network"
        raise ConnectionError(
            f"cannot open a zenoh session ({options.mode}) to {where}: {err}. Is the backend or router running "
            "there, and are the user, password and TLS certificate right?"
        ) from None


def _require_auth(config: zenoh.Config, options: LinkOptions, runtime_dir: Path | None) -> None:
    """usrpwd dictionary from the users file, and the default-deny ACL of :func:`backend.service.acl.access_control`."""
    assert options.users_file is not None
    users = read_users(options.users_file)
    folder = Path(runtime_dir) if runtime_dir is not None else options.users_file.parent
    dictionary = folder / f".{options.users_file.name}.zenoh-usrpwd"
    dictionary.write_text("".join(f"{name}:{password}\n" for name, (password, _) in users.items()))
    dictionary.chmod(0o600)
    config.insert_json5("transport/auth/usrpwd/dictionary_file", _json(str(dictionary)))
    config.insert_json5("access_control", _json(access_control({name: role for name, (_, role) in users.items()})))


def declare_access_queryable(session: zenoh.Session, key_expr: str, users: dict[str, str]) -> zenoh.Queryable:
    """Answer ``hexapod/<id>/access/<user>`` with that user's role (the ACL lets only ``<user>`` ask)."""

    def answer(query: zenoh.Query) -> None:
        user = str(query.key_expr).rsplit("/", 1)[-1]
        role = users.get(user)
        query.reply(query.key_expr, encode({"v": PROTOCOL_VERSION, "user": user, "role": role,
                                            "may_command": role in ("operator", "console")}))  # fmt: skip

    return session.declare_queryable(key_expr, answer)
