"""RobotClient's queries against a real zenoh peer on loopback that misbehaves as a loaded link did: a query
zenoh ends unanswered (here the queryable drops it without a reply) is asked once more while the backend is
online, and said in one line when the second ends unanswered too; an error reply's reason is the error."""

from __future__ import annotations

import pytest

from backend.wire.client import QueryError, RobotClient
from backend.wire.link import LinkOptions, open_session
from backend.wire.protocol import Keys
from tests.procs import free_port


@pytest.fixture
def peer():
    """A bare session standing in for the backend: its liveliness token, and queryables the test declares."""
    port = free_port()
    with open_session(LinkOptions(listen=(f"tcp/127.0.0.1:{port}",))) as session:
        token = session.liveliness().declare_token(Keys("hexapod").alive)
        yield session, port
        token.undeclare()


def _client(port: int) -> RobotClient:
    client = RobotClient(LinkOptions(connect=(f"tcp/127.0.0.1:{port}",)), operator="op-q")
    assert client.wait_for(lambda c: c.online, 10.0)
    return client


def test_client_a_query_ended_unanswered_is_asked_once_more(peer):
    session, port = peer
    asked = []

    def answer_the_second(query) -> None:
        asked.append(query.payload.to_bytes() if query.payload is not None else None)
        if len(asked) > 1:
            query.reply(query.key_expr, b'{"v": 2, "answer": 42}')
        query.drop()  # the first: dropped unanswered

    queryable = session.declare_queryable(Keys("hexapod").config, answer_the_second)
    with _client(port) as client:
        assert client.query("config", b"same bytes", timeout_s=10.0) == {"v": 2, "answer": 42}
        assert asked == [b"same bytes", b"same bytes"] and client.unanswered == 1
    queryable.undeclare()


def test_client_a_query_ended_unanswered_twice_is_one_line(peer):
    session, port = peer
    queryable = session.declare_queryable(Keys("hexapod").config, lambda query: query.drop())
    with _client(port) as client, pytest.raises(QueryError) as refused:
        client.query("config", timeout_s=10.0)
    message = str(refused.value)
    assert message.startswith("config: no reply from robot 'hexapod': the query ended unanswered after ")
    assert message.endswith("(the backend is gone, or its link dropped)") and "\n" not in message
    assert client.unanswered == 2
    queryable.undeclare()


def test_client_an_error_reply_is_its_reason_and_a_silent_backend_times_out(peer):
    session, port = peer
    queryable = session.declare_queryable(
        Keys("hexapod").config, lambda query: query.reply_err(b'{"v": 2, "reason": "not today"}')
    )
    held = []  # kept, never answered (a query let go is ended by zenoh)
    silent = session.declare_queryable(Keys("hexapod").description, held.append)
    with _client(port) as client:
        with pytest.raises(QueryError, match=r"^config: not today$"):
            client.query("config")
        with pytest.raises(QueryError, match=r"^description: no reply from robot 'hexapod' within 2 s$"):
            client.query("description", timeout_s=2.0)
        assert client.unanswered == 0
    queryable.undeclare()
    silent.undeclare()
