"""The service commands (backend, router, teleop) refuse bad arguments with a message naming them."""

import os
import subprocess
import sys
import time

import pytest

from tests.procs import free_port


def _hexapod(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "backend.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **(env or {})},
        stdin=subprocess.DEVNULL,
    )


@pytest.mark.parametrize(
    ("args", "status", "message"),
    [
        (["backend", "--rate", "-5"], 2, "positive"),
        (["backend", "--rate", "nan"], 2, "finite"),
        (["backend", "--speed", "fast"], 2, "expected a number"),
        (["backend", "--rate", "5000"], 1, "state_rate_hz"),
        (["backend", "--robot-id", "a/b"], 1, "robot id"),
        (["backend", "--mode", "client"], 1, "client mode needs --connect"),
        (["backend", "--mode", "bridge"], 2, "invalid choice"),
        (["backend", "--listen", "127.0.0.1"], 1, "endpoint must look like"),
        (["backend", "--users", "/no/such/file"], 1, "no such file"),
        (["backend", "--tls-cert", "/etc/hostname"], 1, "--tls-key"),
        (["backend", "--config", "/no/such.json5"], 1, "no such file"),
        (["teleop", "--user", "ana"], 1, "HEXAPOD_PASSWORD"),
        (["console", "--host", "0.0.0.0"], 1, "refusing to serve the console on 0.0.0.0 without --users"),
        (["console", "--host", "192.168.1.7", "--port", "1"], 1, "anyone who reaches the port could drive the robot"),
        (["console", "--users", "/no/such/file"], 1, "No such file"),
    ],
)
def test_cli_service_commands_refuse_bad_arguments(args, status, message):
    result = _hexapod(*args)
    assert result.returncode == status, result.stderr
    assert message in result.stderr


def test_cli_backend_refuses_a_malformed_users_file(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("ana:secret:operator\nbob-without-a-role\n")
    result = _hexapod("backend", "--users", str(users), "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert result.returncode == 1 and "users.txt:2: expected name:password:role" in result.stderr
    users.write_text("ana:secret:admin\n")
    result = _hexapod("backend", "--users", str(users), "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert result.returncode == 1 and "role must be one of operator, viewer" in result.stderr


def test_cli_teleop_says_what_to_check_when_nothing_listens():
    result = _hexapod("teleop", "--mode", "client", "--connect", f"tcp/127.0.0.1:{free_port()}")
    assert result.returncode == 1
    assert "cannot open a zenoh session" in result.stderr and "Is the backend or router running" in result.stderr


def test_cli_backend_runs_for_a_duration_and_exits_cleanly():
    result = _hexapod("backend", "--listen", f"tcp/127.0.0.1:{free_port()}", "--speed", "max", "--duration", "1")
    assert result.returncode == 0, result.stderr
    assert "stopped after 500 ticks" in result.stdout


def test_cli_backend_refuses_a_bad_terrain_file_naming_it(tmp_path):
    bad = tmp_path / "broken.pcd"
    bad.write_bytes(b"VERSION .7\nFIELDS x y z\n")
    args = ("backend", "--listen", f"tcp/127.0.0.1:{free_port()}", "--speed", "max", "--duration", "0.1")
    result = _hexapod(*args, "--terrain", str(bad))
    assert result.returncode == 1 and "broken.pcd" in result.stderr


@pytest.mark.parametrize(
    ("args", "status", "message"),
    [
        (["--terrain", "/no/such.pcd"], 1, "No such file"),
        (["--terrain", "static/terrains/ramp.laz", "--gait", "flying"], 2, "unknown gait"),
        (["--terrain", "static/terrains/ramp.laz", "--vx", "5"], 2, "speed must be within +-1 m/s"),  # the CLI, at once
        (["--terrain", "static/terrains/ramp.laz", "--start-dy", "3"], 1, "start offset must be within"),
        (["--terrain", "static/terrains/ramp.laz", "--start-dy", "inf"], 2, "expected a finite number"),
    ],
)
def test_cli_scenario_terrain_refuses_bad_arguments(args, status, message, tmp_path):
    result = _hexapod("scenario", "terrain", *args, "--out", str(tmp_path))
    assert result.returncode == status and message in result.stderr, result.stderr


def test_backend_walks_compliant_unless_asked_not_to():
    """`hexapod backend` walks with the foot impedances, touch-down sensing and posture on, so the swings land
    on a loaded terrain's map; `--no-compliance` walks stiff."""
    from backend.cli.main import _parser as build_parser
    from backend.service.backend import Backend, ServiceConfig
    from backend.wire.link import LinkOptions

    for compliance in (True, False):
        with Backend(ServiceConfig(compliance=compliance), LinkOptions()) as backend:  # closes its session
            assert backend.controller.compliance.enabled is compliance
    assert build_parser().parse_args(["backend"]).compliance
    assert build_parser().parse_args(["backend", "--compliance"]).compliance
    assert not build_parser().parse_args(["backend", "--no-compliance"]).compliance
    assert ServiceConfig().compliance


def test_backend_that_is_not_stepping_leaves_the_cpu_idle():
    """A backend whose loop does not step (paused, or built and not yet run) publishes nothing and sleeps: its
    publisher thread spun at full speed when a state was due and none had come, and two backends left open
    by a test slowed the rest of that test worker several-fold (the rough-terrain walks took 10x)."""
    from backend.service.backend import Backend, ServiceConfig
    from backend.wire.link import LinkOptions

    with Backend(ServiceConfig(), LinkOptions()):
        time.sleep(0.2)
        cpu0, wall0 = time.process_time(), time.monotonic()
        time.sleep(1.0)
        cpu = (time.process_time() - cpu0) / (time.monotonic() - wall0)
    assert cpu < 0.2, f"{cpu:.0%} of a core while idle"


def test_cli_console_refuses_plaintext_passwords_and_console_user_writes_a_salted_hash(tmp_path):
    users = tmp_path / "web-users.txt"
    users.write_text("alice:hunter2hunter2:operator\n")
    result = _hexapod("console", "--users", str(users), "--port", str(free_port()))
    assert result.returncode == 1 and "web-users.txt:1: the password field must be a scrypt hash" in result.stderr
    users.unlink()
    result = _hexapod("console-user", str(users), "alice", env={"HEXAPOD_PASSWORD": "short"})
    assert result.returncode == 1 and "at least 8 characters" in result.stderr
    for name, role in (("alice", "operator"), ("vic", "viewer"), ("alice", "viewer")):
        result = _hexapod("console-user", str(users), name, "--role", role, env={"HEXAPOD_PASSWORD": "correct horse"})
        assert result.returncode == 0, result.stderr
    text = users.read_text()
    assert "correct horse" not in text and text.count("scrypt$") == 2
    assert [line.split(":")[::2] for line in text.splitlines()] == [["vic", "viewer"], ["alice", "viewer"]]
    assert users.stat().st_mode & 0o777 == 0o600
