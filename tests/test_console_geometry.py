"""The console's pure helpers: quaternions, composed poses, meshes, colour maps, operator and scenario logic."""

import math

import numpy as np
import pytest

from console import geometry as g
from console.history import StabilityHistory
from console.operator import BUTTON_HOLD_S, KEY_HOLD_S, LEASE_RENEW_S, Motion, Operator
from console.scenario import PAPER_FORCES_N, PushSequence, push_left_of, tripod_135_supports


def _quat_axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def _matrix(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def test_geometry_quat_multiply_matches_rotation_matrix_product():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = (q / np.linalg.norm(q) for q in rng.normal(size=(2, 4)))
        np.testing.assert_allclose(_matrix(g.quat_multiply(a, b)), _matrix(a) @ _matrix(b), atol=1e-12)
        v = rng.normal(size=3)
        np.testing.assert_allclose(g.quat_rotate(a, v), _matrix(a) @ v, atol=1e-12)


def test_geometry_compose_poses_known_case():
    # link at (1, 0, 0) turned 90 deg about z; geom 0.5 m along the link's x, tilted 90 deg about the link's x
    link_q = _quat_axis_angle([0, 0, 1], math.pi / 2)
    geom_q = _quat_axis_angle([1, 0, 0], math.pi / 2)
    pos, quat = g.compose_poses(np.array([1.0, 0, 0]), link_q, np.array([0.5, 0, 0]), geom_q)
    np.testing.assert_allclose(pos, [1.0, 0.5, 0.0], atol=1e-12)
    # the geom's z axis: rotated to -y by the tilt, then to +x by the turn
    np.testing.assert_allclose(_matrix(quat)[:, 2], [1.0, 0.0, 0.0], atol=1e-12)


def test_geometry_batches_pose_every_geom_from_its_link():
    description = {"links": [
        {"name": "a", "geoms": [{"type": "box", "half_size_m": [0.1, 0.2, 0.3], "rgba": [1, 0, 0, 1],
                                 "pos_m": [0, 0, 0.1], "quat_wxyz": [1, 0, 0, 0]}]},
        {"name": "b", "geoms": [{"type": "sphere", "radius_m": 0.03, "rgba": [0, 0, 1, 1]}]},
        {"name": "c", "geoms": [{"type": "sphere", "radius_m": 0.03, "rgba": [0, 0, 1, 1], "pos_m": [0, 0, -0.1]}]},
    ]}  # fmt: skip
    batches = g.batches_from_description(description)
    assert [len(b.link_index) for b in batches] == [1, 2] and batches[0].rgb == (255, 0, 0)
    turn = _quat_axis_angle([1, 0, 0], math.pi)  # upside down
    links = np.array([[0, 0, 1, 1, 0, 0, 0], [1, 1, 1, 1, 0, 0, 0], [2, 0, 0.5, *turn]])
    pos, _ = batches[1].world_poses(links)
    np.testing.assert_allclose(pos, [[1, 1, 1], [2, 0, 0.6]], atol=1e-12)
    pos, _ = batches[0].world_poses(links)
    np.testing.assert_allclose(pos, [[0, 0, 1.1]])


@pytest.mark.parametrize(
    "geom, extent",
    [
        ({"type": "box", "half_size_m": [0.1, 0.2, 0.3]}, [0.1, 0.2, 0.3]),
        ({"type": "sphere", "radius_m": 0.05}, [0.05, 0.05, 0.05]),
        ({"type": "cylinder", "radius_m": 0.05, "half_length_m": 0.2}, [0.05, 0.05, 0.2]),
        ({"type": "capsule", "radius_m": 0.05, "half_length_m": 0.2}, [0.05, 0.05, 0.25]),
    ],
)
def test_geometry_primitive_meshes_have_the_described_extent_and_outward_faces(geom, extent):
    vertices, faces = g.geom_mesh(geom)
    np.testing.assert_allclose(np.abs(vertices).max(axis=0), extent, rtol=1e-9)
    assert faces.min() >= 0 and faces.max() < len(vertices)
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    centroids = (a + b + c) / 3
    # a convex shape centred at the origin: every face normal points away from the centre
    assert np.all(np.einsum("ij,ij->i", normals, centroids) > 0)


def test_geometry_closed_polygon_segments_close_the_loop_and_pad():
    square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    seg = g.closed_polygon_segments(square, 0.01, 6)
    assert seg.shape == (6, 2, 3)
    np.testing.assert_allclose(seg[3], [[0, 1, 0.01], [0, 0, 0.01]])
    np.testing.assert_allclose(seg[4], seg[5])
    assert np.all(seg[4, 0] == seg[4, 1])  # padding collapses to a point
    assert np.all(g.closed_polygon_segments(None, 0.0, 6)[..., 2] < 0)


def test_geometry_force_arrows_scale_with_force():
    arrows = g.force_arrows([[1, 2, 0]], [[0, 0, 200.0]], m_per_n=1e-3)
    np.testing.assert_allclose(arrows, [[[1, 2, 0], [1, 2, 0.2]]])


def test_geometry_colour_maps_span_their_range():
    colors = g.height_colors(np.array([0.0, 0.5, 1.0, np.nan]))
    np.testing.assert_array_equal(colors[0], [68, 1, 84])  # viridis ends
    np.testing.assert_array_equal(colors[2], [253, 231, 37])
    np.testing.assert_array_equal(colors[3], colors[0])  # holes draw at the low end
    trav = g.traversability_colors(np.array([0.0, 1.0]))
    assert trav[0, 0] > trav[0, 1] and trav[1, 1] > trav[1, 0]  # red blocked, green free


def test_geometry_heightfield_mesh_places_rows_along_y():
    heights = np.array([[0.0, 0.1, 0.2], [0.3, 0.4, 0.5]])
    vertices, faces = g.heightfield_mesh(heights, 0.5, np.array([-1.0, 2.0]))
    assert vertices.shape == (6, 3) and faces.shape == (4, 3)
    np.testing.assert_allclose(vertices[5], [0.0, 2.5, 0.5])
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    assert np.all(np.cross(b - a, c - a)[:, 2] > 0)  # faces look up


def test_geometry_yaw_of_turned_body():
    assert g.yaw_of(g.quat_about_z(0.7)) == pytest.approx(0.7)


# ---------------------------------------------------------------- operator


def test_operator_holding_streams_velocity_then_one_stop():
    op = Operator("console-1")
    op.hold(Motion.FORWARD, 0.0)
    first = op.tick(0.05, None)
    assert [c.name for c in first] == ["velocity"] and first[0].fields["vx_mps"] == pytest.approx(0.15)
    op.hold(Motion.TURN_LEFT, 0.1)
    both = op.tick(0.15, None)[0].fields
    assert both["vx_mps"] > 0 and both["yaw_rate_rad_s"] > 0
    assert op.tick(0.1 + BUTTON_HOLD_S + 0.01, None)[0].fields["vx_mps"] == 0.0  # released: one zero velocity
    assert op.tick(0.1 + BUTTON_HOLD_S + 0.05, None) == []
    op.hold(Motion.LEFT, 5.0)
    op.release(Motion.LEFT)  # let go: stops at once
    assert op.tick(5.01, None) == []


def test_operator_key_intent_outlasts_the_keyboard_repeat_delay():
    op = Operator("console-1")
    op.key("A", 0.0)
    assert op.velocity(0.5).vy_mps > 0  # browsers auto-repeat a held key after ~0.5 s
    assert op.velocity(KEY_HOLD_S + 0.01) is None


def test_operator_renews_the_lease_only_while_holding_it():
    op = Operator("console-1")
    assert op.tick(10.0, "someone-else") == []
    assert [c.fields for c in op.tick(10.0, "console-1")] == [{"action": "renew"}]
    assert op.tick(10.0 + LEASE_RENEW_S / 2, "console-1") == []
    assert op.tick(10.0 + LEASE_RENEW_S, "console-1")[0].name == "lease"


def test_operator_cruise_streams_until_stopped():
    op = Operator("console-1")
    op.set_latched(True)
    assert op.tick(0.0, None)[0].name == "velocity"
    op.send("gait", gait="quadruped")
    assert [c.name for c in op.tick(0.05, None)] == ["gait", "velocity"]
    op.stop()
    assert op.tick(0.1, None)[0].fields["vx_mps"] == 0.0 and not op.latched


# ---------------------------------------------------------------- scenario and history


def _state(t, swing=(), yaw=0.0, margin=0.9):
    return {
        "t_s": t,
        "body": {"quat_wxyz": list(g.quat_about_z(yaw))},
        "legs": [
            {"leg": i + 1, "phase": "swing" if i + 1 in swing else "stance", "force_n": [0, 0, 200.0]} for i in range(6)
        ],
        "stability": {"margin": margin, "margin_predicted": margin - 0.05},
    }


def test_scenario_push_goes_to_the_robots_left():
    np.testing.assert_allclose(push_left_of(_state(0), 100.0), [0.0, 100.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(push_left_of(_state(0, yaw=math.pi / 2), 100.0), [-100.0, 0.0, 0.0], atol=1e-9)
    assert tripod_135_supports(_state(0, swing=(2, 4, 6))) and not tripod_135_supports(_state(0, swing=(1, 3, 5)))


def test_scenario_replays_three_pushes_when_tripod_135_supports():
    seq = PushSequence()
    assert [c.name for c in seq.update(_state(100.0))] == ["reset", "gait"]
    pushes, t = [], 100.0
    while not seq.done and t < 200:
        t += 0.02
        swing = (2, 4, 6) if int(t / 0.85) % 2 else (1, 3, 5)
        margin = 0.3 if pushes and t - pushes[-1][0] < 0.5 else 0.9
        for c in seq.update(_state(t, swing=swing, margin=margin)):
            if c.name == "push":
                pushes.append((t, c.fields))
                assert tripod_135_supports(_state(t, swing=swing))
    assert [p[1]["force_n"][1] for p in pushes] == list(PAPER_FORCES_N)
    fired = np.array([p[0] for p in pushes]) - 100.0
    due = np.array(seq.push_times_s)
    assert np.all(fired >= due - 1e-9) and np.all(fired < due + 2 * 0.85)  # at the next 1-3-5 support
    assert due[0] == pytest.approx(7.0) and np.allclose(np.diff(due), 9.0)
    assert [r.min_margin for r in seq.results] == [0.3, 0.3, 0.3]
    assert seq.done and "3/3" in seq.progress(_state(t))


def test_history_windows_and_restarts():
    h = StabilityHistory(window_s=1.0)
    for k in range(100):
        h.append(_state(k * 0.02, swing=(1,) if k % 2 else ()))
    t, measured, predicted, threshold = h.margins(0.25)
    assert np.all(measured == 0.9) and np.all(predicted < measured)
    assert t[0] == pytest.approx(0.98) and t[-1] == pytest.approx(1.98) and np.all(threshold == 0.25)
    rows = h.gait_timeline()
    assert set(np.round(rows[1], 3)) == {6.0, 6.6} and set(rows[6]) == {1.0}
    h.append(_state(0.0))  # a restarted backend's clock starts again
    assert len(h) == 1


def test_history_thins_a_long_window_to_its_point_budget_and_keeps_the_same_samples():
    h = StabilityHistory(window_s=15.0, max_points=100)
    for k in range(750):  # 15 s at 50 Hz
        h.append(_state(k * 0.02))
    t = h.margins(0.25)[0]
    assert 90 <= len(t) <= 101 and t[-1] == pytest.approx(14.98) and t[0] == pytest.approx(0.0)
    assert np.all(np.diff(t) > 0)
    h.append(_state(750 * 0.02))
    t2 = h.margins(0.25)[0]
    assert t2[-1] == pytest.approx(15.0)
    assert set(np.round(t2[1:-1], 6)) <= set(np.round(t, 6))  # no shimmer: the older samples kept are the same
    assert len(h.foot_forces()[0]) == len(h.gait_timeline()[0]) == len(t2)
    short = StabilityHistory(window_s=1.0, max_points=100)
    for k in range(40):
        short.append(_state(k * 0.02))
    assert len(short.margins(0.25)[0]) == 40  # under the budget nothing is dropped
