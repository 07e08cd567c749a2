"""The heightfield data is what MuJoCo expects: rays cast in a real MuJoCo model hit the map's heights."""

from __future__ import annotations

import mujoco
import numpy as np

from backend.perception import ElevationMap, heightfield_data, terrain_mesh


def _model(hfield) -> tuple[mujoco.MjModel, mujoco.MjData]:
    spec = mujoco.MjSpec()
    field = spec.add_hfield(name="terrain", nrow=hfield.nrow, ncol=hfield.ncol, size=list(hfield.size))
    field.userdata = hfield.data.ravel().tolist()
    spec.worldbody.add_geom(name="terrain", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain", pos=hfield.pos_m)
    model = spec.compile()
    model.hfield_data[:] = hfield.data.ravel()  # run-time data is not normalised for us (DESIGN.md 7)
    return model, mujoco.MjData(model)


def _heights_by_rays(model, data, xy: np.ndarray) -> np.ndarray:
    out = []
    geomid = np.zeros(1, dtype=np.int32)
    for x, y in xy:
        distance = mujoco.mj_ray(model, data, np.array([x, y, 5.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
        out.append(5.0 - distance)
    return np.array(out)


def test_perception_mujoco_heightfield_rows_along_y_and_heights(rng):
    ny, nx, res = 31, 41, 0.05
    xs = -1.0 + (np.arange(nx) + 0.5) * res
    ys = -0.8 + (np.arange(ny) + 0.5) * res
    X, Y = np.meshgrid(xs, ys)
    h = 0.2 + 0.3 * (Y - ys[0]) + 0.1 * np.sin(3 * X)  # rises along y: row order shows
    elevation = ElevationMap((-1.0, -0.8), res, h, np.ones_like(h, bool))
    model, data = _model(heightfield_data(elevation))
    mujoco.mj_forward(model, data)
    picks = rng.integers(0, [ny, nx], (40, 2))
    xy = np.column_stack([xs[picks[:, 1]], ys[picks[:, 0]]])  # at the vertices: exact
    np.testing.assert_allclose(_heights_by_rays(model, data, xy), h[picks[:, 0], picks[:, 1]], atol=2e-4)
    between = rng.uniform([xs[1], ys[1]], [xs[-2], ys[-2]], (40, 2))  # between vertices: the map's bilinear surface
    np.testing.assert_allclose(_heights_by_rays(model, data, between), elevation.height_at(between), atol=0.01)


def test_perception_mujoco_ray_only_mesh_matches(rng):
    h = 0.1 * rng.random((20, 30))
    elevation = ElevationMap((0.0, 0.0), 0.05, h, np.ones_like(h, bool))
    vertices, faces = terrain_mesh(elevation)
    spec = mujoco.MjSpec()
    mesh = spec.add_mesh(name="terrain_rays")
    mesh.uservert = vertices.astype(np.float32).ravel().tolist()
    mesh.userface = faces.ravel().tolist()
    spec.worldbody.add_geom(name="terrain_rays", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="terrain_rays")
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    xs, ys = elevation.cell_centres()
    picks = rng.integers(1, [19, 29], (30, 2))
    xy = np.column_stack([xs[picks[:, 1]], ys[picks[:, 0]]]) + np.array([1e-3, 0.7e-3])  # off the edges
    np.testing.assert_allclose(_heights_by_rays(model, data, xy), h[picks[:, 0], picks[:, 1]], atol=5e-3)
