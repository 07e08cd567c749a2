"""Security on loopback: user/password authentication with operator and viewer roles, TLS, and a
backend and a client that meet only through a router process."""

import shutil
import subprocess
import time

import pytest

from backend.wire.client import RobotClient
from backend.wire.link import LinkOptions
from tests.procs import Proc, backend, client, free_port, running, wait_listening, wait_online

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")


def test_security_viewer_cannot_command_and_a_wrong_password_cannot_connect(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("# name:password:role\nana:op-secret:operator\nvic:view-secret:viewer\n")
    port = free_port()
    with (
        backend(port, "--users", str(users)) as proc,
        client(port, operator="ana", user="ana", password="op-secret") as operator,
        client(port, operator="vic", user="vic", password="view-secret") as viewer,
    ):
        wait_online(operator, proc)
        wait_online(viewer, proc)
        assert viewer.query("config")["robot_id"] == "hexapod"  # viewers may ask
        viewer.send("gait", gait="one-by-one")
        viewer.send("estop")
        time.sleep(1.5)
        assert viewer.state["gait"] == "tripod" and not viewer.state["estop"]
        assert not [e for e in viewer.events() if e.get("operator") == "vic"]  # never reached the backend
        operator.send("gait", gait="quadruped")
        assert viewer.wait_for(lambda c: c.state["gait"] == "quadruped", 10.0)

        for user, password in [("ana", "wrong"), ("mallory", "op-secret")]:
            with pytest.raises(ConnectionError, match="Unable to connect"):
                client(port, mode="client", user=user, password=password)
        with pytest.raises(ConnectionError):
            client(port, mode="client")  # no credentials at all
        with client(port, user="ana", password="wrong") as peer:  # a peer keeps retrying, never gets in
            assert not peer.wait_for(lambda c: c.online or c.state is not None, 3.0)


def _certificates(folder):
    def run(*args):
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
        "-subj", "/CN=hexapod test CA", "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign")  # fmt: skip
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "server.key", "-out", "server.csr", "-subj", "/CN=localhost")
    (folder / "server.ext").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth\n"
    )
    run("x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
        "-out", "server.pem", "-days", "2", "-extfile", "server.ext")  # fmt: skip
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "other.key", "-out", "other.pem", "-days", "2",
        "-subj", "/CN=some other CA")  # fmt: skip
    return folder / "ca.pem", folder / "server.pem", folder / "server.key", folder / "other.pem"


def test_security_tls_listener_serves_clients_that_trust_its_ca(tmp_path):
    ca, cert, key, other = _certificates(tmp_path)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    args = ["backend", "--listen", endpoint, "--tls-cert", str(cert), "--tls-key", str(key)]
    with running(args) as proc, _tls_client(endpoint, ca) as robot:
        wait_online(robot, proc)
        robot.send("gait", gait="quadruped")
        assert robot.wait_for(lambda c: c.state["gait"] == "quadruped", 10.0)
        for untrusted in (None, other):  # no CA, or the wrong one
            with pytest.raises(ConnectionError, match="Unable to connect"):
                _tls_client(endpoint, untrusted, mode="client")


def _tls_client(endpoint, ca, mode="peer"):
    return RobotClient(LinkOptions(mode=mode, connect=(endpoint,), tls_ca=ca), "hexapod")


def test_router_is_the_only_meeting_point_of_backend_and_client():
    port = free_port()
    router = Proc(["router", "--listen", f"tcp/127.0.0.1:{port}"])
    try:
        assert wait_listening(port), router.log()  # it imports for a while on a loaded machine
        with (
            running(["backend", "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}"]) as proc,
            client(port, mode="client", operator="remote") as robot,
        ):
            wait_online(robot, proc)
            assert robot.query("config")["robot_id"] == "hexapod"
            robot.send("gait", gait="one-by-one")
            assert robot.wait_for(lambda c: c.state["gait"] == "one-by-one", 10.0)
            proc.kill()  # liveliness crosses the router too
            assert robot.wait_for(lambda c: not c.online, 10.0)
    finally:
        assert router.stop() == 0
