"""Terrain swaps in a running backend over Zenoh: uploads, bad files, the terrain command, the lease."""

import base64
import time
from pathlib import Path

import numpy as np
import pytest

from backend.wire import protocol
from backend.wire.client import QueryError
from backend.world.ground import GroundGrid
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
    return robot.upload_terrain(data, name, params, timeout_s=UPLOAD_TIMEOUT_S)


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
    since, replies = robot.events_received, robot.replies_received
    robot.send("terrain", path=str(TERRAINS / "no-such-terrain.pcd"))
    assert robot.wait_for(lambda c: any(e["kind"] == "refused" for e in c.events_after(since)), 10.0)
    assert robot.wait_for(lambda c: c.replies_after(replies), 5.0)  # the reason, to this sender alone
    assert "no-such-terrain.pcd: no such terrain" in robot.replies_after(replies)[0].reason
    robot.send("terrain", path=str(TERRAINS / "bricks.laz"))
    assert robot.wait_for(lambda c: c.query("map").get("name") == "bricks.laz", UPLOAD_TIMEOUT_S)


def _grid(message):
    rows, cols = message["shape"]
    heights = np.frombuffer(base64.b64decode(message["heights_b64"]), dtype="<f4").reshape(rows, cols)
    x0, y0 = message["origin_xy_m"]
    res = message["resolution_m"]
    return heights, x0 + res * np.arange(cols), y0 + res * np.arange(rows)


def test_service_lidar_sweep_maps_the_loaded_terrain(robot):
    with pytest.raises(QueryError, match="no LIDAR sweep yet"):
        robot.query("map?source=lidar")
    arrived = []
    sub = robot._session.declare_subscriber(robot.keys.lidar, lambda s: arrived.append(s.payload.to_bytes()))
    try:
        since = robot.events_received
        robot.send("lidar", action="sweep")
        time.sleep(0.01)  # zenoh passes one put per key per 0.5 ms from a session (backend.service.backend)
        robot.send("lidar", action="sweep")
        done = lambda c: any(e["kind"] == "lidar" and "done" in e["message"] for e in c.events_after(since))  # noqa: E731
        assert robot.wait_for(done, 60.0)
        assert any("already running" in e["message"] for e in robot.events_after(since) if e["kind"] == "refused")
        time.sleep(0.5)  # the last points go out just after the event
    finally:
        sub.undeclare()
    messages = [protocol.decode(m) for m in arrived]
    points = np.concatenate([np.frombuffer(base64.b64decode(m["points_b64"]), "<f4").reshape(-1, 3) for m in messages])
    assert len(points) > 5000 and messages[-1]["sweep_progress"] == 1.0
    loaded, seen = robot.query("map"), robot.query("map?source=lidar")
    truth, xs, ys = _grid(loaded)
    mapped, mx, my = _grid(seen)
    ground = GroundGrid.from_heights(truth, (xs[0], ys[0]), loaded["resolution_m"])
    centres = np.stack(np.meshgrid(mx, my), axis=-1)
    inside = (
        (centres[..., 0] > xs[0]) & (centres[..., 0] < xs[-1]) & (centres[..., 1] > ys[0]) & (centres[..., 1] < ys[-1])
    )
    both = inside & np.isfinite(mapped)
    rms = float(np.sqrt(np.mean((mapped - ground.height_at(centres))[both] ** 2)))
    assert both.sum() > 2000 and rms < 0.02, (both.sum(), rms)
    print(f"LIDAR map: {both.sum()} cells observed on the loaded map, RMS {rms * 1000:.1f} mm")


def test_service_terrain_upload_needs_the_lease(robot):
    robot.send("lease", action="acquire")
    with client(robot.test_port, operator="op-b") as other:
        assert other.wait_for(lambda c: c.state is not None, 20.0)
        with pytest.raises(QueryError, match="held by 'op-a'"):
            _upload(other, TERRAINS / "ramp.laz", "ramp.laz")
    assert robot.query("map")["name"] == "bricks.laz"
    robot.send("lease", action="release")


def test_service_backend_walks_a_loaded_terrain_on_its_map():
    """The backend's controller is the terrain scenario's (compliance on by default): on the scanned ramp, walked
    in auto, the swings feel for the ground (touch-downs sensed) on the map's heights: no foot meets the slope
    far above its plan, and the robot walks on without a fall. The walk is chaotic (the commands arrive at
    wall-clock times): in 30 s it made 0.76 m or more in 29 of 29 runs (less than 1 m in 3); in 45 s
    1.64-2.47 m in six runs. With ``--no-compliance``: -0.25 to 0.71 m in 45 s."""
    port = free_port()
    with backend(port, "--speed", "max", "--deadman", "60") as proc, client(port, operator="op-w") as robot:
        wait_online(robot, proc)
        assert robot.query("config")["compliance"] is True
        reply = _upload(robot, TERRAINS / "ramp.laz", "ramp.laz", x_m=-1.3, y_m=0.0)
        assert reply["accepted"]
        assert robot.wait_for(lambda c: abs(c.state["body"]["pos_m"][0] + 1.3) < 0.02, 10.0)
        since = robot.events_received
        robot.send("gait", gait="auto")
        robot.send("velocity", vx_mps=0.08)
        t0 = robot.state["t_s"]
        assert robot.wait_for(lambda c: c.state["t_s"] > t0 + 30.0, 300.0)  # 30 s of its time, however slow
        state = robot.state
        events = robot.events_after(since)
    assert state["body"]["pos_m"][0] > -1.3 + 0.5, state["body"]  # up the ramp
    assert max(abs(a) for a in state["body"]["rpy_rad"][:2]) < 0.3
    touchdowns = [e["message"] for e in events if e["kind"] in ("early", "seek")]
    assert touchdowns, [e["message"] for e in events]
    early = [float(m.split("touched down ")[1].split(" m")[0]) for m in touchdowns if m.endswith("early")]
    assert max(early, default=0.0) < 0.05, early  # planned on the map, not on the flat floor


LIDAR_DIR = Path(__file__).resolve().parents[2] / "shared" / "lidar"


@pytest.mark.skipif(not LIDAR_DIR.is_dir(), reason=f"the real point clouds are not at {LIDAR_DIR}")
def test_service_terrain_real_scans_load_at_their_best_start_or_are_refused_with_the_overview(robot):
    """octomap_scan.xyz stands the robot at its best start pose (progress events in order, the ROI chosen,
    then moved by the operator); simple.laz, with no place to stand, is refused in one line with its
    overview, and the world stays."""
    since = robot.events_received
    reply = _upload(robot, LIDAR_DIR / "octomap_scan.xyz", "octomap_scan.xyz")
    terrain_map = robot.query("map")
    best = terrain_map["start_poses"][0]
    assert reply["start_xy_yaw"] == pytest.approx([best["x_m"], best["y_m"], best["yaw_rad"]], abs=1e-3)
    assert robot.wait_for(lambda c: abs(c.state["body"]["pos_m"][0] - best["x_m"]) < 0.03, 10.0)
    stages = [e.get("stage") for e in robot.events_after(since) if e["kind"] == "terrain" and e.get("stage")]
    assert stages == ["parse", "clean", "map", "poses", "world"], stages
    x0, x1, y0, y1 = terrain_map["roi_m"]
    moved = ",".join(str(v) for v in (x0 + 2.0, x1 + 2.0, y0, y1))
    _upload(robot, LIDAR_DIR / "octomap_scan.xyz", "octomap_scan.xyz", roi=moved)
    assert robot.query("map")["roi_m"] == pytest.approx([x0 + 2.0, x1 + 2.0, y0, y1], abs=1e-3)
    before = robot.query("map")
    with pytest.raises(QueryError, match="no place to stand") as info:
        _upload(robot, LIDAR_DIR / "simple.laz", "simple.laz")
    body = info.value.body
    assert "\n" not in body["reason"] and body["overview"]["points_count"] == 1065
    assert len(base64.b64decode(body["overview"]["points_b64"])) == 1065 * 3 * 4
    assert robot.query("map")["heights_b64"] == before["heights_b64"]
    for bad in ("1,2,3", "0,1,a,b", "5,1,0,1"):
        with pytest.raises(QueryError, match="roi must be"):
            _upload(robot, LIDAR_DIR / "octomap_scan.xyz", "octomap_scan.xyz", roi=bad)
