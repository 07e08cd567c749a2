"""The top-down minimap: world-to-pixel mapping, the terrain raster, and what it draws where (pure numpy), plus
the overlay's redraw only on change and its PNG (a real viser server, no browser)."""

from __future__ import annotations

import base64
import math

import imageio.v3 as iio
import numpy as np
import viser

from console import minimap as mm
from console.scene import Tint


def _grid_map(heights: np.ndarray, origin=(-1.0, -2.0), res=0.1) -> dict:
    return {"kind": "grid", "shape": list(heights.shape), "origin_xy_m": list(origin), "resolution_m": res,
            "heights_b64": base64.b64encode(heights.astype("<f4").tobytes()).decode()}  # fmt: skip


def _state(x: float, y: float, yaw: float) -> dict:
    return {"body": {"pos_m": [x, y, 0.8], "quat_wxyz": [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]}}


def _has(image: np.ndarray, col: float, row: float, rgb, radius: int = 1) -> bool:
    c, r = int(col), int(row)
    patch = image[max(0, r - radius) : r + radius + 1, max(0, c - radius) : c + radius + 1]
    return bool((patch == np.asarray(rgb, np.uint8)).all(axis=-1).any())


def test_minimap_frame_maps_corners_north_up_and_back():
    frame = mm.MapFrame(-2.0, -3.0, 4.0, px=200)
    np.testing.assert_allclose(frame.pixels([(-2.0, -3.0), (2.0, 1.0), (0.0, -1.0)]),
                               [[0.0, 200.0], [200.0, 0.0], [100.0, 100.0]])  # fmt: skip
    xs, ys = frame.centres_m()
    assert xs.shape == (200, 200) and xs[0, 0] == -2.0 + 0.01 and ys[0, 0] == 1.0 - 0.01  # top-left pixel
    np.testing.assert_allclose(frame.pixels(np.column_stack([xs[5, 7], ys[5, 7]])), [[7.5, 5.5]])


def test_minimap_frame_encloses_its_points_snapped_with_a_margin():
    frame = mm.frame_around([(0.3, 0.2), (6.7, -1.4)])
    assert frame.span_m == 10.0 and frame.span_m % mm.SNAP_M == 0  # 6.4 + 2 margins + a snap, rounded up
    assert frame.x0_m <= 0.3 - mm.MARGIN_M and frame.x0_m + frame.span_m >= 6.7 + mm.MARGIN_M
    assert frame.y0_m <= -1.4 - mm.MARGIN_M and frame.y0_m + frame.span_m >= 0.2 + mm.MARGIN_M
    assert mm.frame_around([(0.0, 0.0)]).span_m == mm.MIN_SPAN_M
    assert mm.frame_around(np.full((3, 2), np.nan)).span_m == mm.MIN_SPAN_M  # garbage: the default square


def test_minimap_terrain_raster_samples_the_grid_and_greys_the_unknown():
    heights = np.zeros((20, 30))  # rows along y from y0 = -2, columns along x from x0 = -1, 0.1 m cells
    heights[:, 15:] = 0.5  # a step at x = 0.5
    heights[0, 0] = np.nan
    frame = mm.MapFrame(-1.05, -2.05, 4.0, px=80)  # 5 cm pixels
    grid = mm.decode_grid(_grid_map(heights))
    image = mm.terrain_image(frame, grid)
    low, high = frame.pixels([(0.0, -1.0), (1.0, -1.0)])
    assert not np.array_equal(image[int(low[1]), int(low[0])], image[int(high[1]), int(high[0])])
    corner = frame.pixels([(-1.0, -2.0)])[0]
    assert tuple(image[int(corner[1]) - 1, int(corner[0])]) == mm.COLORS["unknown"]  # the NaN cell
    outside = frame.pixels([(2.5, 1.5)])[0]
    assert tuple(image[int(outside[1]), int(outside[0])]) == mm.COLORS["unknown"]
    np.testing.assert_allclose(mm.grid_corners(grid), [[-1.0, -2.0], [1.9, -0.1]])
    flat = mm.terrain_image(frame, None)
    assert {tuple(c) for c in flat.reshape(-1, 3)} == {mm.COLORS["ground"], mm.COLORS["grid_line"]}


def test_minimap_draws_robot_heading_trail_roi_and_start_poses_where_they_are():
    frame = mm.MapFrame(-2.0, -2.0, 8.0, px=200)  # 4 cm pixels
    base = mm.terrain_image(frame, None)
    poses = [{"x_m": 5.0, "y_m": -1.5, "yaw_rad": 0.0}, {"x_m": -1.5, "y_m": 0.0, "yaw_rad": 1.0}]
    image = mm.render(base, frame, trail_xy_m=[(0.0, -1.0), (2.0, -1.0)], body_xy_m=(3.0, 1.0), yaw_rad=math.pi / 2,
                      roi_m=(-1.0, 3.0, 1.0, 5.0), start_poses=poses)  # fmt: skip
    assert np.array_equal(base, mm.terrain_image(frame, None))  # drawn on a copy
    px = frame.pixels
    body = px([(3.0, 1.0)])[0]
    assert _has(image, body[0] + 5, body[1], mm.COLORS["robot"])  # the body's disc, beside the heading tick
    assert _has(image, body[0], body[1] - 14, mm.COLORS["heading"])  # heading +y: up on the map
    assert not _has(image, body[0], body[1] + 14, mm.COLORS["heading"], radius=2)
    assert _has(image, *px([(1.0, -1.0)])[0], mm.COLORS["trail"])  # along the trail
    assert not _has(image, *px([(1.0, 0.0)])[0], mm.COLORS["trail"], radius=3)
    assert _has(image, *px([(0.0, 3.0)])[0], mm.COLORS["roi"]) and _has(image, *px([(1.0, 4.0)])[0], mm.COLORS["roi"])
    assert not _has(image, *px([(0.0, 4.0)])[0], mm.COLORS["roi"], radius=3)  # the box is an outline
    assert _has(image, *px([(5.0, -1.5)])[0], mm.COLORS["best"])  # the first start pose: the best
    assert _has(image, *px([(-1.5, 0.0)])[0], mm.COLORS["pose"])
    mm.stamp(image, np.array([[-50.0, 500.0], [199.6, 0.2]]), 3.0, (1, 2, 3))  # off the image: clipped, no error
    assert tuple(image[0, 199]) == (1, 2, 3)


def test_minimap_redraws_only_on_change_follows_the_robot_and_forgets_the_trail():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        minimap = mm.Minimap(server.gui)
        flat = {"kind": "flat"}
        minimap.track(_state(0.0, 0.0, 0.0))
        assert minimap.show(flat, None, []) and not minimap.show(flat, None, [])
        first = minimap.frame
        for k in range(1, 400):  # 8 m east: the square grows to keep the robot in view
            minimap.track(_state(0.02 * k, 0.0, 0.0))
        trail = minimap.trail_xy_m
        steps = np.hypot(*np.diff(trail, axis=0).T)
        assert trail[-1, 0] == 7.98 and steps.min() >= mm.TRAIL_STEP_M - 1e-9
        assert steps.max() <= 2 * mm.TRAIL_STEP_M + 1e-9
        assert minimap.show(flat, None, [])
        assert minimap.frame != first and minimap.frame.x0_m + minimap.frame.span_m >= 8.0 + mm.MARGIN_M
        assert minimap.show(flat, None, [], Tint.GREY)  # the tint shows: the robot greys
        at = minimap.frame.pixels([(7.98, 0.0)])[0]
        assert _has(minimap.image, at[0], at[1] + 3, mm.COLORS["grey"])  # below the heading tick (+x)
        minimap.track(_state(3.0, 0.0, 0.0))  # a jump (a reset's teleport, its event not seen yet): a new trail
        assert minimap.trail_xy_m.tolist() == [[3.0, 0.0]]
        minimap.clear_trail()
        minimap.track(_state(0.0, 0.0, 0.0))  # a reset: back at the origin
        assert minimap.show(flat, None, []) and len(minimap.trail_xy_m) == 1
        assert minimap.frame.span_m == mm.MIN_SPAN_M  # the big square went with the trail
        terrain = _grid_map(np.zeros((10, 10)), origin=(20.0, 20.0))
        assert minimap.show(terrain, None, [])  # a new terrain: its grid comes into the square
        assert minimap.frame.x0_m + minimap.frame.span_m >= 20.9
        assert minimap.redraws == 5
        html = minimap.handle.content  # the overlay carries the image drawn last, as a PNG data URL
        assert 'class="hexapod-minimap"' in html and "position:fixed" in html and "pointer-events:none" in html
        data = html.split("data:image/png;base64,", 1)[1].split('"', 1)[0]
        np.testing.assert_array_equal(iio.imread(base64.b64decode(data)), minimap.image)
    finally:
        server.stop()
