"""The shared 3D view: robot, terrain and stability overlays as viser scene handles.

Handles are created once (the robot when its description arrives, the terrain
when a map arrives) and then only mutated; :meth:`RobotScene.update` is called
by the console loop inside ``server.atomic()`` so one pose update reaches the
browsers as one batch.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
import viser

from backend.wire.protocol import decode_grid
from console import geometry as g

SUPPORT_SLOTS = 6
TRAIL_POINTS = 40  # planned swing path kept per leg (~0.8 s at 50 Hz)
MARKER_RADIUS_M = 0.03
GROUND_EPS_M = 0.004  # overlays float this far above the ground so they are not z-fought
COLORS = {
    "support": (40, 200, 255),
    "zmp": (230, 40, 40),
    "zmp_predicted": (255, 160, 0),
    "cog": (40, 80, 230),
    "force": (250, 120, 30),
    "swing": (170, 60, 220),
    "lidar": (255, 60, 200),
    "cloud": (200, 200, 200),
    "push": (255, 20, 147),
}
GREY_RGB = (150, 150, 150)  # the robot while the link is bad: its pose is not the robot's now
ESTOP_RGB, ESTOP_MIX = (230, 30, 30), 0.55  # the robot's colours mixed this much toward red while e-stopped


class Tint:
    """How the robot is drawn: as it is, greyed (link lost or stale), or tinted red (e-stop)."""

    NORMAL = "normal"
    GREY = "grey"
    ESTOP = "estop"


def tinted(rgb: tuple[int, int, int], tint: str) -> tuple[int, int, int]:
    if tint == Tint.GREY:
        return GREY_RGB
    if tint == Tint.ESTOP:
        mixed = (round((1 - ESTOP_MIX) * c + ESTOP_MIX * r) for c, r in zip(rgb, ESTOP_RGB, strict=True))
        return tuple(mixed)  # type: ignore[return-value]
    return rgb


@dataclass
class Layers:
    """What the shared view shows (toggled from the View panel)."""

    terrain: bool = True
    terrain_coloring: str = "height"  # or "traversability"
    point_cloud: bool = True
    support: bool = True
    zmp: bool = True
    cog: bool = True
    forces: bool = True
    swing: bool = True
    lidar: bool = True


class RobotScene:
    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.scene = server.scene
        self.layers = Layers()
        self.updates = 0
        self._robot: list[tuple[g.GeomBatch, viser.BatchedMeshHandle]] = []
        self._robot_keys: list[tuple] = []
        self._foot_links: list[int] = []
        self._foot_radius_m = 0.03
        self._ground_z_m = 0.0
        self._terrain: viser.SceneNodeHandle | None = None
        self._cloud: viser.PointCloudHandle | None = None
        self._map: dict[str, Any] = {"kind": "flat"}
        self._drawn_coloring = self.layers.terrain_coloring
        self._trails: list[deque] = [deque(maxlen=TRAIL_POINTS) for _ in range(6)]
        self._was_swinging = [False] * 6
        self.scene.set_up_direction("+z")
        # No HDRI (it is fetched from the network) and no shadows (software WebGL is slow): plain lights.
        self.scene.configure_environment_map(None)
        self.scene.configure_default_lights(enabled=False)
        self.scene.add_light_ambient("/lights/ambient", intensity=0.6)
        self.scene.add_light_directional("/lights/sun", intensity=2.0, cast_shadow=False,
                                         wxyz=(0.88, 0.28, -0.36, 0.14), position=(3.0, -3.0, 6.0))  # fmt: skip
        server.initial_camera.position = (2.2, -2.6, 1.7)
        server.initial_camera.look_at = (0.0, 0.0, 0.45)
        self._grid = self.scene.add_grid("/ground/grid", width=20.0, height=20.0, cell_size=0.5, section_size=2.0,
                                         position=(0.0, 0.0, 0.001))  # fmt: skip
        self._support = self.scene.add_line_segments(
            "/overlays/support_polygon", g.closed_polygon_segments(None, 0.0, SUPPORT_SLOTS), COLORS["support"],
            thickness=0.012,
        )  # fmt: skip
        self._zmp = self.scene.add_icosphere("/overlays/zmp", MARKER_RADIUS_M, color=COLORS["zmp"])
        self._zmp_pred = self.scene.add_icosphere("/overlays/zmp_predicted", MARKER_RADIUS_M * 0.8,
                                                  color=COLORS["zmp_predicted"])  # fmt: skip
        self._cog = self.scene.add_icosphere("/overlays/cog_ground", MARKER_RADIUS_M, color=COLORS["cog"])
        self._cog_line = self.scene.add_line_segments("/overlays/cog_drop", np.zeros((1, 2, 3)), COLORS["cog"],
                                                      thickness=0.006)  # fmt: skip
        hidden_arrows = np.tile([[0.0, 0.0, -10.0], [0.0, 0.0, -9.9]], (6, 1, 1))  # not zero length: no direction
        self._forces = self.scene.add_arrows("/overlays/foot_forces", hidden_arrows, COLORS["force"],
                                             shaft_radius=0.012, head_radius=0.03, head_length=0.06)  # fmt: skip
        self._swing = self.scene.add_line_segments(
            "/overlays/swing_paths", np.zeros((6 * (TRAIL_POINTS - 1), 2, 3)), COLORS["swing"], thickness=0.008
        )
        self._lidar = self.scene.add_point_cloud("/overlays/lidar", np.zeros((1, 3)), COLORS["lidar"],
                                                 point_size=0.02, visible=False)  # fmt: skip
        self._lidar_drawn = 0
        self._last_body: np.ndarray | None = None
        self._push = self.scene.add_arrows("/overlays/push", np.array([[[0.0, 0.0, -10.0], [0.0, 0.0, -9.9]]]),
                                           COLORS["push"], shaft_radius=0.025, head_radius=0.06, head_length=0.12,
                                           visible=False)  # fmt: skip
        self.tint = Tint.NORMAL

    # ------------------------------------------------------------ robot and terrain (rare)

    def set_robot(self, description: dict[str, Any]) -> None:
        """Create the robot's meshes (once; again only if a restarted backend describes another robot)."""
        batches = g.batches_from_description(description)
        keys = [b.key for b in batches]
        if keys == self._robot_keys and all(
            np.array_equal(b.link_index, old.link_index) for b, (old, _) in zip(batches, self._robot, strict=True)
        ):
            return
        for _, handle in self._robot:
            handle.remove()
        self._robot = []
        n_links = len(description["links"])
        identity = np.tile([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], (n_links, 1))
        for i, batch in enumerate(batches):
            pos, quat = batch.world_poses(identity)
            handle = self.scene.add_batched_meshes_simple(
                f"/robot/part{i}", batch.vertices, batch.faces, batched_wxyzs=quat, batched_positions=pos,
                batched_colors=tinted(batch.rgb, self.tint), opacity=batch.opacity if batch.opacity < 1.0 else None,
                lod="off",
            )  # fmt: skip
            self._robot.append((batch, handle))
        self._robot_keys = keys
        names = [link["name"] for link in description["links"]]
        self._foot_links = [names.index(leg["foot_link"]) for leg in description.get("legs", [])]
        self._foot_radius_m = float(description.get("foot_radius_m", 0.03))

    def set_tint(self, tint: str) -> None:
        """Draw the robot greyed or red-tinted (:class:`Tint`); a no-op when unchanged."""
        if tint == self.tint:
            return
        self.tint = tint
        for batch, handle in self._robot:
            handle.batched_colors = np.array(tinted(batch.rgb, tint), dtype=np.uint8)

    def clear_trails(self) -> None:
        """Forget the swing paths drawn (after a reset: the old paths are not the robot's)."""
        for trail in self._trails:
            trail.clear()
        self._was_swinging = [False] * 6
        self._swing.points = self._swing_segments([])

    def show_push(self, arrow: np.ndarray | None) -> None:
        """The acting push as an arrow (1, 2, 3) [m, world] tip at the point pushed; None hides it."""
        if arrow is None:
            if self._push.visible:
                self._push.visible = False
            return
        self._push.points = np.asarray(arrow, dtype=np.float32)
        if not self._push.visible:
            self._push.visible = True

    def set_terrain(self, terrain_map: dict[str, Any]) -> None:
        """Draw the elevation map (docs/protocol.md "map"): flat ground, or a height grid and raw points."""
        if self._terrain is not None:
            self._terrain.remove()
            self._terrain = None
        if self._cloud is not None:
            self._cloud.remove()
            self._cloud = None
        self._map, self._drawn_coloring = terrain_map, self.layers.terrain_coloring
        self._ground_z_m = float(terrain_map.get("ground_z_m") or 0.0)
        grid = decode_grid(terrain_map)
        if grid is not None:
            h, res = grid["heights"], grid["resolution_m"]
            vertices, faces = g.heightfield_mesh(h, res, np.asarray(grid["first_centre_xy_m"]))
            score = grid["traversability"]
            if self.layers.terrain_coloring == "traversability" and score is not None:
                colors = g.traversability_colors(np.nan_to_num(score, nan=0.0).ravel())
            else:
                colors = g.height_colors(vertices[:, 2])
            mesh = trimesh.Trimesh(vertices, faces, vertex_colors=colors, process=False)
            self._terrain = self.scene.add_mesh_trimesh("/terrain/surface", mesh, visible=self.layers.terrain)
            self._ground_z_m = float(np.nanmin(h))
        else:
            self._terrain = self.scene.add_box("/terrain/surface", color=(150, 145, 135), dimensions=(20.0, 20.0, 0.02),
                                               position=(0.0, 0.0, self._ground_z_m - 0.01),
                                               visible=self.layers.terrain)  # fmt: skip
        points = None if grid is None else grid["points"]
        if points is not None and len(points):
            pts = np.asarray(points, dtype=np.float32)
            self._cloud = self.scene.add_point_cloud("/terrain/points", pts, g.height_colors(pts[:, 2]),
                                                     point_size=0.015, visible=self.layers.point_cloud)  # fmt: skip
        self._grid.position = (0.0, 0.0, self._ground_z_m + 0.001)

    def apply_layers(self) -> None:
        lay = self.layers
        if lay.terrain_coloring != self._drawn_coloring:
            self.set_terrain(self._map)
        if self._terrain is not None:
            self._terrain.visible = lay.terrain
        if self._cloud is not None:
            self._cloud.visible = lay.point_cloud
        self._support.visible = lay.support
        self._zmp.visible = self._zmp_pred.visible = lay.zmp
        self._cog.visible = self._cog_line.visible = lay.cog
        self._forces.visible = lay.forces
        self._swing.visible = lay.swing

    # ------------------------------------------------------------ every pose update (~30 Hz)

    def update(self, state: dict[str, Any], lidar_points: Any = None) -> None:
        """Pose the robot and the overlays from one state message (call inside ``server.atomic()``)."""
        links = np.asarray(state["links"], dtype=float)
        if self._robot and len(links) > max(int(b.link_index.max()) for b, _ in self._robot):
            for batch, handle in self._robot:
                pos, quat = batch.world_poses(links)
                handle.batched_positions = pos
                handle.batched_wxyzs = quat
        z = self._ground_z_m + GROUND_EPS_M
        s = state["stability"]
        self._support.points = g.closed_polygon_segments(s.get("support_polygon_m"), z, SUPPORT_SLOTS)
        self._place(self._zmp, s.get("zmp_m"), z)
        self._place(self._zmp_pred, s.get("zmp_predicted_m"), z)
        cog = s.get("cog_m")
        if cog is not None:
            self._cog.position = (cog[0], cog[1], z)
            self._cog_line.points = np.array([[[cog[0], cog[1], cog[2]], [cog[0], cog[1], z]]])
        if self._foot_links and len(links) > max(self._foot_links):
            feet = links[self._foot_links, :3] - [0.0, 0.0, self._foot_radius_m]
            self._forces.points = g.force_arrows(feet, [leg["force_n"] for leg in state["legs"]])
        self._swing.points = self._swing_segments(state["legs"])
        if lidar_points is not None and len(lidar_points) and len(lidar_points) != self._lidar_drawn:
            self._lidar.points = np.asarray(lidar_points, dtype=np.float32)
            self._lidar.colors = np.broadcast_to(np.array(COLORS["lidar"], np.uint8), (len(lidar_points), 3))
            self._lidar.visible = self.layers.lidar
            self._lidar_drawn = len(lidar_points)
        self._last_body = np.asarray(state["body"]["pos_m"], dtype=float)
        self.updates += 1

    @staticmethod
    def _place(handle: viser.SceneNodeHandle, xy: list[float] | None, z: float) -> None:
        if xy is None:
            handle.position = (0.0, 0.0, -10.0)
        else:
            handle.position = (xy[0], xy[1], z)

    def _swing_segments(self, legs: list[dict[str, Any]]) -> np.ndarray:
        """The planned foot path of each leg's current (or last) swing, as fixed-count segments."""
        out = np.zeros((6, TRAIL_POINTS - 1, 2, 3))
        out[..., 2] = -10.0
        for i, leg in enumerate(legs[:6]):
            swinging = leg["phase"] == "swing"
            if swinging and not self._was_swinging[i]:
                self._trails[i].clear()
            self._was_swinging[i] = swinging
            if swinging and leg.get("foot_planned_m") is not None:
                self._trails[i].append(leg["foot_planned_m"])
            trail = np.asarray(self._trails[i], dtype=float)
            if len(trail) >= 2:
                n = len(trail) - 1
                out[i, :n, 0], out[i, :n, 1] = trail[:-1], trail[1:]
                out[i, n:] = trail[-1]
        return out.reshape(-1, 2, 3)

    @property
    def body_position(self) -> np.ndarray | None:
        return self._last_body
