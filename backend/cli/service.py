"""The service sub-commands of ``hexapod``: backend, teleop, console, console-user, demo and router."""

from __future__ import annotations

import argparse
import contextlib
import signal
import threading
from pathlib import Path

from backend.cli.args import duration, positive, speed


def _add_page_arguments(parser: argparse.ArgumentParser) -> None:
    """Where the console's web page is served."""
    parser.add_argument("--host", default="127.0.0.1", help="address the web page is served on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8080, help="web page port (default 8080)")


def add_service_parsers(commands: argparse._SubParsersAction) -> None:
    from backend.recording.cli import add_record_arguments, add_replay_parser
    from backend.wire.link import DEFAULT_ENDPOINT, add_link_arguments

    backend = commands.add_parser("backend", help="run the robot (sim + controller) as a Zenoh service")
    backend.add_argument("--robot-id", default="hexapod", help="key prefix hexapod/<id>/ (default hexapod)")
    backend.add_argument("--rate", type=positive, default=50.0, help="state messages per second (default 50)")
    backend.add_argument(
        "--speed", type=speed, default=1.0, help="simulated seconds per wall second, or 'max' (default 1)"
    )
    backend.add_argument("--deadman", type=positive, default=0.5, help="velocity commands expire after [s]")
    backend.add_argument("--lease-timeout", type=positive, default=3.0, help="a silent operator loses control [s]")
    backend.add_argument("--duration", type=duration, default=None, help="stop after this many simulated seconds")
    backend.add_argument(
        "--terrain", type=Path, default=None, metavar="FILE", help="start on this point-cloud terrain (any format)"
    )
    backend.add_argument(
        "--compliance",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="foot impedances, touch-down sensing and posture: the swings land on a loaded terrain's map "
        "(default on; --no-compliance walks stiff on the flat ground it expects)",
    )
    backend.add_argument(
        "--terrain-dir",
        type=Path,
        action="append",
        default=[],
        metavar="DIR",
        help="the terrain command loads files only from these folders (repeatable; default the bundled samples)",
    )
    backend.add_argument(
        "--max-upload-mb", type=positive, default=256.0, help="largest terrain upload or file [MiB] (default 256)"
    )
    backend.add_argument(
        "--upload-part-kb",
        type=positive,
        default=1024.0,
        help="an upload larger than this comes in parts of at most this size [KiB] (default 1024)",
    )
    backend.add_argument(
        "--parse-memory-mb",
        type=positive,
        default=1024.0,
        help="memory a terrain parse may use in its sandbox process [MiB] (default 1024)",
    )
    backend.add_argument(
        "--parse-timeout", type=positive, default=90.0, help="a terrain parse is stopped after this long [s]"
    )
    add_link_arguments(backend, listener=True)
    add_record_arguments(backend)
    backend.add_argument("--record-dir", type=Path, default=None, metavar="FOLDER",
                         help="where the record command (the console's Record toggle) writes its recordings "
                         "(default: the command is refused)")  # fmt: skip
    backend.add_argument("--record-budget-mb", type=positive, default=4096.0, metavar="MB",
                         help="the record command is refused once FOLDER's .mcap files hold this much (default "
                         "4096); each of its recordings stops at --record-max-mb")  # fmt: skip
    backend.set_defaults(default_listen=(DEFAULT_ENDPOINT,))

    teleop = commands.add_parser("teleop", help="drive a robot from the terminal keyboard over Zenoh")
    teleop.add_argument("--robot-id", default="hexapod", help="which robot (default hexapod)")
    add_link_arguments(teleop, listener=False)
    teleop.set_defaults(default_connect=(DEFAULT_ENDPOINT,))

    console = commands.add_parser("console", help="the operator console (viser, in a browser) for a running backend")
    console.add_argument("--robot-id", default="hexapod", help="which robot (default hexapod)")
    _add_page_arguments(console)
    console.add_argument("--users", type=Path, default=None, metavar="FILE", dest="web_users",  # not Zenoh's --users
                         help="log each browser tab in: name:scrypt-hash:role lines (hexapod console-user); "
                         "needed to serve beyond loopback")  # fmt: skip
    console.add_argument("--session-timeout", type=positive, default=8 * 3600.0, metavar="S",
                         help="a login lasts this long [s] (default 8 h)")  # fmt: skip
    console.add_argument("--allow-origin", action="append", default=[], metavar="URL",
                         help="another Origin the page may be opened from, e.g. https://robot.lan:8080")  # fmt: skip
    add_link_arguments(console, listener=False)
    console.set_defaults(default_connect=(DEFAULT_ENDPOINT,))

    user = commands.add_parser("console-user", help="add or replace a console login (password from "
                               "$HEXAPOD_PASSWORD or asked for)")  # fmt: skip
    user.add_argument("file", type=Path, help="the console's users file (created if missing)")
    user.add_argument("name", help="user name")
    user.add_argument("--role", choices=("operator", "viewer"), default="operator", help="default operator")

    demo = commands.add_parser("demo", help="backend and console together on loopback; prints the URL to open")
    demo.add_argument("--robot-id", default="hexapod", help="robot id (default hexapod)")
    _add_page_arguments(demo)
    demo.add_argument("--zenoh-port", type=int, default=7447, help="backend's loopback Zenoh port (default 7447)")

    add_replay_parser(commands)

    router = commands.add_parser("router", help="a Zenoh router (a Python session in router mode)")
    add_link_arguments(router, listener=True)
    router.set_defaults(default_listen=(DEFAULT_ENDPOINT,), mode="router")


def _cmd_backend(args: argparse.Namespace) -> int:
    from backend.control.plan_process import start_planner_process
    from backend.loading.files import BUNDLED_TERRAINS
    from backend.loading.sandbox import MIB, SandboxedLoader, SandboxLimits
    from backend.recording.cli import recording_from_args
    from backend.service.config import ServiceConfig
    from backend.service.recording_toggle import RecordFolder
    from backend.wire.link import link_options

    # the arguments first (light modules: a bad one is refused in a fraction of a second), then the planner
    # process, which imports the planner while this process imports the rest
    config = ServiceConfig(
        robot_id=args.robot_id,
        state_rate_hz=args.rate,
        speed=args.speed,
        deadman_s=args.deadman,
        lease_timeout_s=args.lease_timeout,
        compliance=args.compliance,
        terrain_dirs=tuple(args.terrain_dir) or (BUNDLED_TERRAINS,),
        max_upload_bytes=round(args.max_upload_mb * MIB),
        upload_part_bytes=max(1, round(args.upload_part_kb * 1024)),
        record_folder=None
        if args.record_dir is None
        else RecordFolder(args.record_dir, round(args.record_max_mb * MIB), round(args.record_budget_mb * MIB)),
    )
    link = link_options(args, default_listen=args.default_listen)
    limits = SandboxLimits(
        memory_bytes=round(args.parse_memory_mb * MIB),
        cpu_s=max(1, round(args.parse_timeout)),
        wall_s=args.parse_timeout,
    )
    planner = start_planner_process()
    from backend.service.backend import run_backend
    from backend.world.ground import ground_from_file

    loader = SandboxedLoader(ground_from_file, limits)  # the backend closes it (TerrainWorker.close)
    with _stop_on_signals() as stop, recording_from_args(args, config.robot_id, "backend") as recording:
        print(
            f"hexapod backend {config.robot_id!r}: {link.mode}, listen {list(link.listen)}, "
            f"connect {list(link.connect)}; Ctrl-C stops",
            flush=True,
        )
        try:
            backend = run_backend(config, link, stop, args.duration, terrain=args.terrain, ground_loader=loader,
                                  recording=recording, planner_process=planner)  # fmt: skip
        finally:
            loader.close()
    print(f"stopped after {backend.ticks} ticks, {backend.deadline_misses} deadline misses", flush=True)
    return 0


def _cmd_teleop(args: argparse.Namespace) -> int:
    from backend.wire.link import link_options
    from backend.wire.teleop import run_teleop

    if not args.connect and not args.listen:
        args.connect = list(args.default_connect)
    return run_teleop(link_options(args), args.robot_id)


def _cmd_console(args: argparse.Namespace) -> int:
    from backend.wire.link import link_options
    from console.accounts import Accounts
    from console.app import run_console
    from console.tabs import ConsoleAccess, check_host

    if not args.connect and not args.listen:
        args.connect = list(args.default_connect)
    accounts = Accounts(args.web_users, args.session_timeout) if args.web_users is not None else None
    access = ConsoleAccess(accounts=accounts, extra_origins=tuple(args.allow_origin))
    check_host(args.host, access)
    with _stop_on_signals() as stop:
        return run_console(link_options(args), args.robot_id, args.host, args.port, stop, access)


def _cmd_console_user(args: argparse.Namespace) -> int:
    import getpass
    import os

    from backend.wire.link import PASSWORD_ENV
    from console.accounts import Role, add_account

    password = os.environ.get(PASSWORD_ENV)
    if password is None:
        password = getpass.getpass(f"password for {args.name}: ")
        if getpass.getpass("again: ") != password:
            raise ValueError("the two passwords differ")
    add_account(args.file, args.name, password, Role(args.role))
    print(f"{args.file}: {args.name} ({args.role}) saved as a salted scrypt hash", flush=True)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from console.demo import run_demo

    with _stop_on_signals() as stop:
        return run_demo(args.robot_id, args.host, args.port, args.zenoh_port, stop)


def _cmd_router(args: argparse.Namespace) -> int:
    from backend.wire.link import declare_access_queryable, link_options, open_session, read_users

    link = link_options(args, default_listen=args.default_listen)
    with _stop_on_signals() as stop, open_session(link) as session:
        if link.users_file is not None:  # it checks the passwords: it tells each user its role
            users = {name: role for name, (_, role) in read_users(link.users_file).items()}
            declare_access_queryable(session, "hexapod/*/access/*", users)
        print(f"hexapod router: listening on {list(link.listen)}; Ctrl-C stops", flush=True)
        stop.wait()
    return 0


@contextlib.contextmanager
def stop_on_signals():
    """An Event set by SIGINT or SIGTERM, so services close their sessions and exit cleanly."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


_stop_on_signals = stop_on_signals  # the name this module's commands use


def _cmd_replay(args: argparse.Namespace) -> int:
    from backend.recording.cli import cmd_replay

    return cmd_replay(args)


HANDLERS = {
    "replay": _cmd_replay,
    "backend": _cmd_backend,
    "router": _cmd_router,
    "teleop": _cmd_teleop,
    "console": _cmd_console,
    "console-user": _cmd_console_user,
    "demo": _cmd_demo,
}
