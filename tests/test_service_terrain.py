"""Terrain swaps in a running backend over Zenoh: uploads, bad files, the terrain command, the lease."""

import base64
import time
from pathlib import Path

import numpy as np
import pytest

from backend.client import QueryError
from tests.procs import backend, client, free_port, wait_online

TERRAINS = Path(__file__).parents[1] / "static" / "terrains"
UPLOAD_TIMEOUT_S = 60.0


@pytest.fixture(scope="module")
def robot():
    port = free_port()
    with backend(port, "--lease-timeout", "60") as proc, client(port, operator="op-a") as r:
        wait_online(r, proc)
        r.test_port = port
        yield r


def _upload(robot, path_or_bytes, name, **params):
    data = path_or_bytes.read_bytes() if isinstance(path_or_bytes, Path) else path_or_bytes
    selector = ";".join(f"{k}={v}" for k, v in {"name": name, "operator": robot.operator, **params}.items())
    return robot.query(f"terrain?{selector}", payload=data, timeout_s=UPLOAD_TIMEOUT_S)


def test_service_terrain_upload_replaces_the_ground_and_stands_the_robot_on_it(robot):
    assert robot.query("config")["terrain_upload"] is True
    assert robot.query("map")["kind"] == "flat"
    reply = _upload(robot, TERRAINS / "rubble.pcd", "rubble.pcd", x_m=-1.3, y_m=0.0)
    assert reply["accepted"] and reply["name"] == "rubble.pcd"
    terrain_map = robot.query("map")
    assert terrain_map["kind"] == "grid" and terrain_map["name"] == "rubble.pcd"
    rows, cols = terrain_map["shape"]
    assert rows * cols * 4 == len(base64.b64decode(terrain_map["heights_b64"]))
    assert robot.wait_for(lambda c: abs(c.state["body"]["pos_m"][0] + 1.3) < 0.02, 10.0)
    assert robot.wait_for(lambda c: any(e["kind"] == "terrain" and "rubble.pcd" in e["message"] for e in c.events()), 5)
    t0 = robot.state["t_s"]
    time.sleep(1.0)
    state = robot.state
    assert state["t_s"] > t0 and sum(leg["contact"] for leg in state["legs"]) >= 3  # standing on the rubble
    assert state["body"]["pos_m"][2] > 0.75 and max(abs(a) for a in state["body"]["rpy_rad"][:2]) < 0.1


BAD_FILES = [
    (b"", "empty.pcd", "empty"),
    (b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1000\nHEIGHT 1\nPOINTS 1000\n"
     b"DATA binary\n" + b"\x00" * 100, "truncated.pcd", "truncated.pcd"),
    (b"\x89garbage\xff" * 50, "corrupt.laz", "corrupt.laz"),
    (b"nan nan nan\n" * 500, "nans.xyz", "nans.xyz"),
    (np.random.default_rng(0).normal(0, 1e6, (2000, 3)).tobytes(), "huge.xyz", "huge.xyz"),
    (b"1 2 3\n" * 10, "cloud.docx", "unknown extension"),
]  # fmt: skip


@pytest.mark.parametrize(("data", "name", "reason"), BAD_FILES)
def test_service_terrain_bad_uploads_are_refused_and_the_terrain_stays(robot, data, name, reason):
    before = robot.query("map")
    with pytest.raises(QueryError, match=reason):
        _upload(robot, data, name)
    after = robot.query("map")
    assert after.get("name") == before.get("name") and after.get("heights_b64") == before.get("heights_b64")
    t0 = robot.state["t_s"]
    assert robot.wait_for(lambda c: c.state["t_s"] > t0 + 0.1, 5.0)  # the loop keeps running


def test_service_terrain_command_loads_a_file_on_the_backend_machine(robot):
    since = len(robot.events())
    robot.send("terrain", path=str(TERRAINS / "no-such-terrain.pcd"))
    assert robot.wait_for(lambda c: any(e["kind"] == "refused" for e in c.events()[since:]), 10.0)
    assert "no-such-terrain.pcd" in next(e for e in robot.events()[since:] if e["kind"] == "refused")["message"]
    robot.send("terrain", path=str(TERRAINS / "bricks.laz"))
    assert robot.wait_for(lambda c: c.query("map").get("name") == "bricks.laz", UPLOAD_TIMEOUT_S)


def test_service_terrain_upload_needs_the_lease(robot):
    robot.send("lease", action="acquire")
    with client(robot.test_port, operator="op-b") as other:
        assert other.wait_for(lambda c: c.state is not None, 20.0)
        with pytest.raises(QueryError, match="held by 'op-a'"):
            _upload(other, TERRAINS / "ramp.laz", "ramp.laz")
    assert robot.query("map")["name"] == "bricks.laz"
    robot.send("lease", action="release")
