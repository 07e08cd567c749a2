"""Refusals go to their sender alone, real processes on loopback with a users file: alice's terrain command is
refused with the full reason on her own reply key, the events stream (which every viewer reads) carries only a
short line, and bob, subscribed to alice's reply key, gets nothing (the access-control list refuses him)."""

from __future__ import annotations

import threading
import time

from backend.wire.link import open_session
from tests.procs import running, wait_online
from tests.test_identity import _net, _users

SHORT = "the reason went to alice alone"


def test_service_replies_terrain_refusal_reaches_the_requester_only(tmp_path):
    net = _net("tcp", tmp_path)
    users = _users(tmp_path)
    overheard: list[bytes] = []
    heard_any = threading.Event()

    def eavesdrop(sample) -> None:
        overheard.append(sample.payload.to_bytes())
        heard_any.set()

    with (
        running(["backend", *net.listener_args, "--users", str(users), "--lease-timeout", "60"]) as proc,
        net.client("alice") as alice,
        net.client("vic") as vic,
        open_session(net.link("bob")) as raw_bob,
    ):
        wait_online(alice, proc)
        wait_online(vic, proc)
        bob_sub = raw_bob.declare_subscriber("hexapod/hexapod/reply/alice/**", eavesdrop)
        time.sleep(0.5)
        since, replies = vic.events_received, alice.replies_received
        alice.send("terrain", path="/etc/passwd")
        assert alice.wait_for(lambda c: c.replies_after(replies), 10.0)
        reply = alice.replies_after(replies)[0]
        assert not reply.accepted and reply.command == "terrain"
        assert "passwd: no such terrain in the terrain folders" in reply.reason
        assert vic.wait_for(lambda c: any(e["kind"] == "refused" for e in c.events_after(since)), 5.0)
        event = next(e for e in vic.events_after(since) if e["kind"] == "refused")
        assert SHORT in event["message"] and "passwd" not in event["message"], event["message"]
        # a garbage command: the full reason on the reply key too, and on events as before
        alice.send_raw("velocity", b'{"vx_mps": "fast"}')
        assert alice.wait_for(lambda c: len(c.replies_after(replies)) >= 2, 5.0)
        assert "velocity command: vx_mps: expected `float`, got `str`" in alice.replies_after(replies)[1].reason
        assert vic.replies_received == 0  # vic sent nothing: nothing came on vic's key
        assert not heard_any.wait(1.0), overheard  # bob's subscription to alice's replies got nothing
        bob_sub.undeclare()
