"""Foxglove's well-known messages made from ours, so that Foxglove or Lichtblick shows the robot walking in 3D
with no code of ours (types and schemas from ``foxglove-sdk``; written by :mod:`backend.recording.writer`).

- ``/tf`` (``foxglove.FrameTransforms``): ``world`` -> ``body`` (the state's body pose) and ``world`` ->
  each link (the state's ``links``, named as in the description), at the state's time;
- ``/robot_scene`` (``foxglove.SceneUpdate``): one entity per link, locked to its frame, with the link's
  geoms (box, sphere, cylinder for cylinders and capsules, triangle lists for meshes), so the robot is drawn;
- ``/lidar_cloud`` and ``/terrain_cloud`` (``foxglove.PointCloud``): the LIDAR's world-frame points, and the
  loaded terrain's elevation grid as one point per known cell.

The plots need nothing of Foxglove's: any numeric field of our JSON channels plots (``/stability`` has the
margin, ZMP and foot forces as flat fields).
"""

from __future__ import annotations

from typing import Any

import foxglove.messages as fox
import msgspec
import numpy as np

from backend.recording.channels import StabilityPlot
from backend.wire import protocol

WORLD = "world"
BODY = "body"
MAX_TERRAIN_POINTS = 250_000  # a 2 cm grid of 10 x 10 m; a larger grid is subsampled evenly
_XYZ_FIELDS = [
    fox.PackedElementField(name=axis, offset=4 * i, type=fox.PackedElementFieldNumericType.Float32)
    for i, axis in enumerate("xyz")
]


def timestamp(ns: int) -> fox.Timestamp:
    return fox.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _transform(stamp: fox.Timestamp, child: str, pose: Any) -> fox.FrameTransform:
    """``pose``: [x, y, z, qw, qx, qy, qz] of ``child`` in the world."""
    x, y, z, qw, qx, qy, qz = pose
    return fox.FrameTransform(
        timestamp=stamp,
        parent_frame_id=WORLD,
        child_frame_id=child,
        translation=fox.Vector3(x=x, y=y, z=z),
        rotation=fox.Quaternion(x=qx, y=qy, z=qz, w=qw),
    )


def frame_transforms(state: Any, link_names: list[str], ns: int) -> fox.FrameTransforms:
    """The body and every link of one state message (links beyond ``link_names`` are named ``link<i>``)."""
    body, stamp = state.body, timestamp(ns)
    transforms = [_transform(stamp, BODY, (*body.pos_m, *body.quat_wxyz))]
    for i, pose in enumerate(state.links):
        name = link_names[i] if i < len(link_names) else f"link{i}"
        transforms.append(_transform(stamp, name, pose))
    return fox.FrameTransforms(transforms=transforms)


def stability_plot(state: Any) -> StabilityPlot:
    """The flat stability figures of one state message."""
    st = state.stability
    zmp, multibody = st.zmp_m or (None, None), st.zmp_multibody_m or (None, None)
    return StabilityPlot(
        t_s=state.t_s,
        margin=st.margin,
        margin_predicted=st.margin_predicted,
        zmp_x_m=zmp[0],
        zmp_y_m=zmp[1],
        zmp_multibody_x_m=multibody[0],
        zmp_multibody_y_m=multibody[1],
        foot_force_z_n=[leg.force_n[2] for leg in state.legs],
        foot_force_filtered_z_n=[leg.force_filtered_z_n for leg in state.legs],
        contacts=sum(leg.contact for leg in state.legs),
        total_force_n=st.total_force_n,
    )


def point_cloud(points_w_m: np.ndarray, ns: int) -> fox.PointCloud:
    """World-frame points (k, 3) [m] as float32 x, y, z."""
    data = np.ascontiguousarray(np.asarray(points_w_m, dtype="<f4").reshape(-1, 3)).tobytes()
    return fox.PointCloud(timestamp=timestamp(ns), frame_id=WORLD, point_stride=12, fields=_XYZ_FIELDS, data=data)


def lidar_cloud(lidar: Any, ns: int) -> fox.PointCloud:
    """A ``lidar`` message's points."""
    return point_cloud(protocol.decode_floats(lidar.points_b64, (lidar.count, 3)), ns)


class _Grid(msgspec.Struct):
    """The fields of a ``map`` message the terrain cloud needs (the rest, points and overview, skipped)."""

    kind: str
    origin_xy_m: tuple[float, float] | None = None
    resolution_m: float | None = None
    shape: tuple[int, int] | None = None
    heights_b64: str | None = None


def terrain_cloud(map_bytes: bytes, ns: int) -> fox.PointCloud | None:
    """A ``map`` message of kind ``grid`` as one point per known cell (None for flat ground). Decoded into
    the few fields it needs: a map is megabytes, and every C call here holds the GIL for its whole length."""
    grid = msgspec.json.decode(map_bytes, type=_Grid)
    if grid.kind != "grid" or grid.shape is None or grid.heights_b64 is None or grid.resolution_m is None:
        return None
    heights = protocol.decode_floats(grid.heights_b64, grid.shape)
    rows, cols = np.nonzero(np.isfinite(heights))
    stride = max(1, int(np.ceil(np.sqrt(rows.size / MAX_TERRAIN_POINTS))))
    keep = (rows % stride == 0) & (cols % stride == 0)
    rows, cols = rows[keep], cols[keep]
    x0, y0 = grid.origin_xy_m or (0.0, 0.0)
    res = grid.resolution_m
    points = np.column_stack([x0 + cols * res, y0 + rows * res, heights[rows, cols]])
    return point_cloud(points, ns)


def _pose(geom: dict[str, Any]) -> fox.Pose:
    x, y, z = geom["pos_m"]
    qw, qx, qy, qz = geom["quat_wxyz"]
    return fox.Pose(position=fox.Vector3(x=x, y=y, z=z), orientation=fox.Quaternion(x=qx, y=qy, z=qz, w=qw))


def _color(geom: dict[str, Any]) -> fox.Color:
    r, g, b, a = geom.get("rgba", (0.6, 0.6, 0.6, 1.0))
    return fox.Color(r=r, g=g, b=b, a=a)


def _entity(link: dict[str, Any], ns: int) -> fox.SceneEntity:
    parts: dict[str, list[Any]] = {"cubes": [], "spheres": [], "cylinders": [], "triangles": []}
    for geom in link["geoms"]:
        kind, pose, color = geom["type"], _pose(geom), _color(geom)
        if kind == "box":
            sx, sy, sz = (2.0 * h for h in geom["half_size_m"])
            parts["cubes"].append(fox.CubePrimitive(pose=pose, size=fox.Vector3(x=sx, y=sy, z=sz), color=color))
        elif kind == "sphere":
            d = 2.0 * geom["radius_m"]
            parts["spheres"].append(fox.SpherePrimitive(pose=pose, size=fox.Vector3(x=d, y=d, z=d), color=color))
        elif kind in ("cylinder", "capsule"):  # a capsule drawn as its cylinder with the caps' length
            d, length = 2.0 * geom["radius_m"], 2.0 * geom["half_length_m"] + (kind == "capsule") * geom["radius_m"]
            size = fox.Vector3(x=d, y=d, z=length)
            parts["cylinders"].append(
                fox.CylinderPrimitive(pose=pose, size=size, bottom_scale=1.0, top_scale=1.0, color=color)
            )
        elif kind == "mesh":
            vertices = geom["vertices_m"]
            points = [fox.Point3(x=v[0], y=v[1], z=v[2]) for face in geom["faces"] for v in (vertices[i] for i in face)]
            parts["triangles"].append(fox.TriangleListPrimitive(pose=pose, points=points, color=color))
    return fox.SceneEntity(timestamp=timestamp(ns), frame_id=link["name"], id=link["name"], frame_locked=True, **parts)


def robot_scene(description: dict[str, Any], ns: int) -> fox.SceneUpdate:
    """The robot's links as scene entities locked to the link frames of ``/tf`` (drawn for ever)."""
    return fox.SceneUpdate(entities=[_entity(link, ns) for link in description.get("links", [])])
