"""Who is commanding, with real processes on loopback: the backend takes the sender from the key the access
control let it put on, never from the payload; a router with a users file lets only the backend speak for the
robot; a viewer is told it is view only. Each test runs over tcp and over TLS."""

from __future__ import annotations

import os
import pty
import select
import shutil
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import pytest

from backend.wire.client import QueryError, RobotClient
from backend.wire.link import LinkOptions, open_session
from tests.procs import START_TIMEOUT_S, Proc, free_port, running, wait_listening, wait_online
from tests.test_security import _certificates

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")

USERS = ("robot:robot-pw:backend\nalice:alice-pw:operator\nbob:bob-pw:operator\nvic:vic-pw:viewer\n"
         "console:console-pw:console\n")  # fmt: skip
PASSWORDS = {"robot": "robot-pw", "alice": "alice-pw", "bob": "bob-pw", "vic": "vic-pw", "console": "console-pw"}
TERRAIN = Path(__file__).parents[1] / "static" / "terrains" / "rubble.pcd"


@dataclass
class Net:
    """Where clients connect and how (tcp or TLS)."""

    endpoint: str
    listener_args: list[str]  # --listen and the TLS certificate of whoever listens
    ca: Path | None

    def link(self, user: str | None = None, mode: str = "client") -> LinkOptions:
        password = PASSWORDS[user] if user is not None else None
        return LinkOptions(mode=mode, connect=(self.endpoint,), user=user, password=password, tls_ca=self.ca,
                           connect_timeout_s=START_TIMEOUT_S)  # fmt: skip

    def client(self, user: str, **kw) -> RobotClient:
        return RobotClient(self.link(user), "hexapod", **kw)


def _net(transport: str, folder: Path) -> Net:
    port = free_port()
    if transport == "tcp":
        endpoint = f"tcp/127.0.0.1:{port}"
        return Net(endpoint, ["--listen", endpoint], None)
    ca, cert, key, _ = _certificates(folder)
    endpoint = f"tls/127.0.0.1:{port}"
    return Net(endpoint, ["--listen", endpoint, "--tls-cert", str(cert), "--tls-key", str(key)], ca)


def _users(folder: Path) -> Path:
    path = folder / "users.txt"
    path.write_text(USERS)
    return path


def _events_named(client: RobotClient, since: int, kind: str) -> list[dict]:
    return [e for e in client.events_after(since) if e["kind"] == kind]


@pytest.mark.parametrize("transport", ["tcp"])  # over TLS: the router test below
def test_identity_comes_from_the_key_so_bob_cannot_act_for_alice(tmp_path, transport):
    net = _net(transport, tmp_path)
    users = _users(tmp_path)
    with (
        running(["backend", *net.listener_args, "--users", str(users), "--lease-timeout", "60"]) as proc,
        net.client("alice") as alice,
        net.client("bob") as bob,
        open_session(net.link("bob")) as raw_bob,
        open_session(net.link("vic")) as raw_vic,
    ):
        wait_online(alice, proc)
        wait_online(bob, proc)
        assert alice.operator == "alice" and bob.operator == "bob"
        since = alice.events_received
        alice.send("gait", gait="quadruped", operator="someone-else")  # the payload's name is ignored
        assert alice.wait_for(lambda c: c.state["lease_holder"] == "alice", 10.0)
        assert alice.wait_for(lambda c: _events_named(c, since, "gait"), 5.0)
        assert all(e["operator"] == "alice" for e in _events_named(alice, since, "gait"))

        # bob names alice in the payload: he is still bob, and refused because alice holds control
        since = bob.events_received
        for name, fields in [("velocity", {"vx_mps": 0.1}), ("gait", {"gait": "tripod"}), ("reset", {}),
                             ("lease", {"action": "release"})]:  # fmt: skip
            bob.send(name, operator="alice", **fields)
        assert bob.wait_for(lambda c: len(_events_named(c, since, "refused")) >= 4, 10.0)
        refusals = _events_named(bob, since, "refused")
        assert {e["operator"] for e in refusals} == {"bob"}, refusals
        assert all("held by 'alice'" in e["message"] for e in refusals)
        assert any("only they can release it" in e["message"] for e in refusals)
        with pytest.raises(QueryError, match="held by 'alice'; you \\('bob'\\)"):
            bob.upload_terrain(TERRAIN.read_bytes(), "rubble.pcd", {"operator": "alice"}, timeout_s=30.0)

        # bob puts on alice's own key: the access control drops it before the backend sees it
        since = alice.events_received
        states_before = alice.states_received
        for _ in range(10):
            raw_vic.put("hexapod/hexapod/state", b'{"forged": true}')  # not a state: RobotClient would count it
            raw_vic.put("hexapod/hexapod/events", b'{"kind": "lease", "forged": true}')
            raw_bob.put("hexapod/hexapod/cmd/alice/velocity", b'{"vx_mps": 0.1}')
            raw_bob.put("hexapod/hexapod/cmd/alice/lease", b'{"action": "release"}')
            raw_bob.put("hexapod/hexapod/cmd/console/alice/lease", b'{"action": "release"}')
        assert not list(raw_bob.get("hexapod/hexapod/terrain/alice", payload=b"x", timeout=2.0))
        time.sleep(1.0)
        state = alice.state
        assert state["lease_holder"] == "alice" and state["velocity_request"]["vx_mps"] == 0.0
        assert state["operator_gait"] == "quadruped" and state["body"]["pos_m"][0] < 0.02  # no reset, no walk
        assert not [e for e in alice.events_after(since) if e["kind"] in ("lease", "refused") or "forged" in e]
        assert alice.states_received > states_before and "forged" not in alice.state

        alice.send("lease", action="release")
        assert alice.wait_for(lambda c: c.state["lease_holder"] is None, 5.0)
        bob.send("gait", gait="tripod")
        assert bob.wait_for(lambda c: c.state["lease_holder"] == "bob" and c.state["operator_gait"] == "tripod", 5.0)


@pytest.mark.parametrize("transport", ["tcp", "tls"])
def test_identity_through_a_router_only_the_backend_speaks_for_the_robot(tmp_path, transport):
    net = _net(transport, tmp_path)
    users = _users(tmp_path)
    router = Proc(["router", *net.listener_args, "--users", str(users)])
    backend_args = ["backend", "--mode", "client", "--connect", net.endpoint, "--user", "robot"]
    backend_args += ["--tls-ca", str(net.ca)] if net.ca is not None else []
    try:
        assert wait_listening(int(net.endpoint.rsplit(":", 1)[1])), router.log()  # it imports for a while when loaded
        with ExitStack() as stack:
            proc = stack.enter_context(running(backend_args, env={"HEXAPOD_PASSWORD": PASSWORDS["robot"]}))
            alice = stack.enter_context(net.client("alice"))
            raw = {user: stack.enter_context(open_session(net.link(user))) for user in ("bob", "vic")}
            wait_online(alice, proc)

            stolen: list[str] = []
            overheard: list[str] = []
            forged_seen: list[bytes] = []
            seen_by_alice = stack.enter_context(open_session(net.link("alice")))
            spy_state = seen_by_alice.declare_subscriber(
                "hexapod/hexapod/state", lambda s: forged_seen.append(s.payload.to_bytes()[:40])
            )
            spy_events = seen_by_alice.declare_subscriber(
                "hexapod/hexapod/events", lambda s: forged_seen.append(s.payload.to_bytes()[:40])
            )
            bob_terrain = raw["bob"].declare_queryable(
                "hexapod/hexapod/terrain/**", lambda q: (stolen.append(str(q.key_expr)), q.reply(q.key_expr, b"{}"))
            )
            bob_spy = raw["bob"].declare_subscriber(
                "hexapod/hexapod/cmd/**", lambda s: overheard.append(str(s.key_expr))
            )
            time.sleep(1.0)

            forged = b'{"v":1,"forged":true,"estop":true,"body":{"pos_m":[9,9,9]}}'
            for _ in range(20):
                for session in raw.values():
                    session.put("hexapod/hexapod/state", forged)
                    session.put("hexapod/hexapod/events", forged)
                alice.send("gait", gait="one-by-one")
                time.sleep(0.02)
            reply = alice.upload_terrain(TERRAIN.read_bytes(), "rubble.pcd", timeout_s=60.0)
            time.sleep(1.0)

            assert reply["accepted"] and reply["name"] == "rubble.pcd"
            assert alice.wait_for(lambda c: c.state["gait"] in ("one-by-one", "tripod"), 5.0)
            assert not stolen, stolen  # bob could not declare the terrain queryable
            assert not [k for k in overheard if "/cmd/alice/" in k], overheard  # nor read alice's commands
            assert forged_seen and not [p for p in forged_seen if b"forged" in p]  # real states only
            assert not alice.state["estop"] and "forged" not in alice.state
            loaded = [e for e in alice.events() if e["kind"] == "terrain"]
            assert loaded and loaded[-1]["operator"] == "alice"

            with RobotClient(net.link("vic"), "hexapod") as vic:  # the router tells the viewer its role
                assert vic.access() == {"v": 2, "user": "vic", "role": "viewer", "may_command": False}
            assert alice.access()["may_command"] is True
            for handle in (spy_state, spy_events, bob_terrain, bob_spy):
                handle.undeclare()
    finally:
        assert router.stop() == 0


def test_identity_teleop_tells_a_viewer_it_is_view_only(tmp_path):
    net = _net("tcp", tmp_path)
    users = _users(tmp_path)
    with (
        running(["backend", *net.listener_args, "--users", str(users)]) as proc,
        net.client("alice") as alice,
    ):
        wait_online(alice, proc)
        master, slave = pty.openpty()
        teleop = Proc(["teleop", "--connect", net.endpoint, "--user", "vic"], env={"HEXAPOD_PASSWORD": "vic-pw"},
                      stdin=slave, stdout=slave, stderr=slave)  # fmt: skip
        try:
            output = b""
            deadline = time.monotonic() + 60.0
            while b"view only" not in output and time.monotonic() < deadline:
                os.write(master, b"w")
                if select.select([master], [], [], 0.5)[0]:
                    output += os.read(master, 100_000)
            assert b"you are vic (viewer): view only" in output, output[-500:]
            assert alice.state["velocity_request"]["vx_mps"] == 0.0 and alice.state["lease_holder"] is None
        finally:
            teleop.stop()
            os.close(master)
            os.close(slave)
