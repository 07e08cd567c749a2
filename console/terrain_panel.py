"""The Terrain tab of an operator's panel: upload, bundled samples, start pose and ROI, and the load's outcome.

A load's progress and outcome show as one line (``status``: bytes are shown by the upload button itself,
then the backend's stages, then loaded or refused), the details folded away below it. The operator picks a
start pose from the found ones, types ``x, y, yaw``, or clicks on the terrain; the ROI the same way. Either
reloads the last file with the new choice (the backend checks the pose: a refusal leaves the world as it
was). Callbacks only record and enqueue; the console does the work.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import viser

from backend.loading.index import SAMPLES_INDEX, read_index, start_pose
from console import terrain_view as tv

NO_LIDAR = "LIDAR scans are not available in this backend yet"
NO_SAMPLES = "no bundled sample terrains found (static/terrains/index.json)"
NO_POSES = "(load a terrain)"


def bundled_terrains(index: Path = SAMPLES_INDEX) -> dict[str, tuple[Path, dict[str, float]]]:
    """Name -> (file, start pose) of the sample terrains listed in static/terrains/index.json."""
    samples = {}
    for entry in read_index(index):
        path = index.parent / entry["file"]
        if path.is_file():
            pose = start_pose(entry)
            start = {} if pose is None else dict(zip(("x_m", "y_m", "yaw_rad"), pose, strict=True))
            samples[f"{entry['name']} ({entry['file']})"] = (path, start)
    return samples


class TerrainTab:
    """The Terrain tab's controls for one operator (``panel``: its OperatorPanel; ``console``: the Console)."""

    def __init__(self, gui: viser.GuiApi, panel: Any, console: Any) -> None:
        self.panel, self.console = panel, console
        self._picking: str | None = None  # "start" or "roi": the next click on the terrain sets it
        self._poses: list[dict[str, float]] = []
        self.upload = gui.add_upload_button(
            "Upload point cloud", icon=viser.Icon.UPLOAD,
            hint="PCD, PLY, LAS/LAZ (COPC too), XYZ/CSV, NPY (parsed by the backend)",
        )  # fmt: skip
        self.terrain_note = gui.add_markdown("")
        self.status = gui.add_markdown("terrain: flat ground")
        with gui.add_folder("details", expand_by_default=False):
            self.details = gui.add_markdown("")

        @self.upload.on_upload
        def _(event: viser.GuiEvent) -> None:
            file = event.target.value
            console.upload_terrain(panel, file.name, file.content)

        samples = bundled_terrains()
        names = tuple(samples) or ("(none)",)
        self.samples = gui.add_dropdown("bundled samples", names, disabled=not samples,
                                        hint=None if samples else NO_SAMPLES)  # fmt: skip
        self.load_sample = gui.add_button("Load sample", disabled=not samples, icon=viser.Icon.MAP)

        @self.load_sample.on_click
        def _(_: viser.GuiEvent) -> None:
            sample = samples.get(self.samples.value)
            if sample is not None:
                path, start = sample
                console.upload_terrain(panel, path.name, path.read_bytes(), start)

        with gui.add_folder("Start pose and region", expand_by_default=True):
            self.pose_list = gui.add_dropdown("start poses found", (NO_POSES,), disabled=True)
            self.start_text = gui.add_text("start x, y [m], yaw [deg]", "", hint="e.g. -10.1, -3.7, 180")
            starts = gui.add_button_group("start", ("Stand here", "Pick on terrain"))
            self.roi_text = gui.add_text("ROI x0, x1, y0, y1 [m]", "", hint="the world's region of the cloud")
            rois = gui.add_button_group("region", ("Load region", "Pick centre on terrain"))
            self.pick_note = gui.add_markdown("")

        @self.pose_list.on_update
        def _(_: viser.GuiEvent) -> None:
            labels = [tv.pose_label(i, p) for i, p in enumerate(self._poses)]
            if self.pose_list.value in labels:
                pose = self._poses[labels.index(self.pose_list.value)]
                self.start_text.value = self._start_text(pose)

        @starts.on_click
        def _(event: viser.GuiEvent) -> None:
            if event.target.value == "Stand here":
                self._reload(start=True)
            else:
                self._pick("start")

        @rois.on_click
        def _(event: viser.GuiEvent) -> None:
            if event.target.value == "Load region":
                self._reload(roi=True)
            else:
                self._pick("roi")

        self.lidar = gui.add_button("LIDAR scan", disabled=True, hint=NO_LIDAR)

        @self.lidar.on_click
        def _(_: viser.GuiEvent) -> None:
            if self.lidar.disabled:
                panel.notify(f"LIDAR: {NO_LIDAR}", color="yellow")
            else:
                panel.operator.send("lidar", action="sweep")

        self.metrics = gui.add_markdown("")

    # ------------------------------------------------------------ the operator's choices

    @staticmethod
    def _start_text(pose: dict[str, float]) -> str:
        return f"{pose['x_m']:.2f}, {pose['y_m']:.2f}, {math.degrees(pose['yaw_rad']):.0f}"

    def _reload(self, *, start: bool = False, roi: bool = False) -> None:
        try:
            fields = tv.parse_start(self.start_text.value) if start else None
            box = tv.parse_roi(self.roi_text.value) if roi else None
        except ValueError as err:
            self.show_outcome(f"not sent: {err}", "")
            return
        self.console.reload_terrain(self.panel, start=fields, roi=box)

    def _pick(self, what: str) -> None:
        self._picking = what
        target = "the start" if what == "start" else "the region's centre"
        self.pick_note.content = f"click on the terrain to place {target}"
        client = self.panel.client

        @client.scene.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            client.scene.remove_click_callback("all")
            self.console.picked(self, event.ray_origin, event.ray_direction)

    def place(self, point_xy: tuple[float, float] | None) -> None:
        """A click landed at ``point_xy`` (or missed the ground): fill the field being picked (console loop)."""
        what, self._picking = self._picking, None
        self.pick_note.content = ""
        if point_xy is None or what is None:
            self.pick_note.content = "the click missed the ground; try again"
            return
        x, y = point_xy
        if what == "start":
            yaw = 0.0
            try:
                yaw = tv.parse_numbers(self.start_text.value, 3, "start")[2]
            except ValueError:
                pass
            self.start_text.value = f"{x:.2f}, {y:.2f}, {yaw:.0f}"
        else:
            current = self.console.overlay.roi_m or (x - 6.0, x + 6.0, y - 6.0, y + 6.0)
            x0, x1, y0, y1 = tv.roi_centred(current, x, y)
            self.roi_text.value = f"{x0:.1f}, {x1:.1f}, {y0:.1f}, {y1:.1f}"

    # ------------------------------------------------------------ from the console loop

    def show_outcome(self, line: str, details: str) -> None:
        """One short line (callers shorten what they quote), the rest folded into the details."""
        self.status.content = tv.one_line(line, 2 * tv.MESSAGE_CHARS)
        self.details.content = details

    def show_world(self, start_poses: list[dict[str, float]], roi: tuple[float, float, float, float] | None,
                   start: list[float] | None) -> None:  # fmt: skip
        """The loaded (or refused) cloud's start poses, ROI and the pose the robot stands at."""
        self._poses = list(start_poses)
        labels = tuple(tv.pose_label(i, p) for i, p in enumerate(self._poses)) or (NO_POSES,)
        self.pose_list.options = labels
        self.pose_list.value = labels[0]
        self.pose_list.disabled = not self._poses
        if start is not None:
            self.start_text.value = self._start_text({"x_m": start[0], "y_m": start[1], "yaw_rad": start[2]})
        if roi is not None:
            self.roi_text.value = ", ".join(f"{v:.1f}" for v in roi)
