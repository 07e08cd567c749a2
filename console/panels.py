"""The console's panels: shared read-outs (status, plots, view) and each operator's own controls.

Callbacks here only record intents (in the tab's :class:`~console.operator.Operator`)
or enqueue jobs for the console; the console loop sends, queries and redraws.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from console.drive_panel import DriveTab
from console.geometry import yaw_of
from console.history import StabilityHistory
from console.notices import Notices
from console.operator import Operator
from console.scenario import PAPER_FORCES_N, PUSH_DURATION_S, PUSH_POINT_BODY_M
from console.scene import Layers
from console.status import status_markdown as status_markdown  # re-exported: its old home
from console.terrain_panel import TerrainTab
from console.terrain_view import one_line

LEG_COLORS = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4")
PUSH_DIRECTIONS = {"left": 90.0, "right": -90.0, "forward": 0.0, "backward": 180.0}
PUSH_HEIGHTS = {"top of the body": list(PUSH_POINT_BODY_M), "centre of mass": None}
RESET_CONFIRM_M = 0.05  # a reset that moves the body further than this (or turns it RESET_CONFIRM_RAD) asks first
RESET_CONFIRM_RAD = math.radians(5.0)
NO_TERRAIN_UPLOAD = "terrain upload is not available in this backend"
NO_RECORD_TOGGLE = "recording is off in this backend (start it with --record-dir FOLDER)"


def _plot(gui: viser.GuiApi, title: str, series: tuple, n: int, y_range: tuple[float, float] | None, order: float):
    empty = tuple(np.array([0.0, 1.0]) for _ in range(n + 1))
    scales: dict[str, Any] = {"x": uplot.Scale(time=False, auto=True)}
    if y_range is not None:
        scales["y"] = uplot.Scale(auto=False, range=y_range)
    return gui.add_uplot(empty, (uplot.Series(label="t [s]"), *series), title=title, scales=scales, aspect=2.0,
                         order=order)  # fmt: skip


class SharedPanel:
    """Read-outs every browser sees (server GUI): status, event log, stability plots, view toggles."""

    def __init__(self, server: viser.ViserServer, layers: Layers, on_layers: Callable[[], None], *,
                 view_controls: bool = True) -> None:  # fmt: skip
        """``view_controls``: the shared layer toggles for every browser (False: each operator gets them after
        logging in, see :func:`add_view_controls`)."""
        gui = server.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        self.banner = gui.add_html("", order=5)  # position: fixed, over the 3D view (console.alerts)
        self.status = gui.add_markdown("**backend: connecting...**", order=10)
        with gui.add_folder("Stability", order=30):
            self.margin_plot = _plot(gui, "margin", (
                uplot.Series(label="measured", stroke="#d62728", width=2),
                uplot.Series(label="predicted", stroke="#ff9f1c", width=1.5),
                uplot.Series(label="threshold", stroke="#555555", width=1, dash=[5, 5]),
            ), 3, (0.0, 1.05), 31)  # fmt: skip
            self.force_plot = _plot(gui, "foot vertical force [N]", tuple(
                uplot.Series(label=f"{k + 1}", stroke=LEG_COLORS[k], width=1.5) for k in range(6)
            ), 6, None, 32)  # fmt: skip
            self.gait_plot = _plot(gui, "gait timeline (up = swing; leg 1 on top)", tuple(
                uplot.Series(label=f"{k + 1}", stroke=LEG_COLORS[k], width=2) for k in range(6)
            ), 6, (0.5, 7.0), 33)  # fmt: skip
        with gui.add_folder("Events", order=40, expand_by_default=False):
            self.events = gui.add_markdown("(none yet)")
        if view_controls:
            add_view_controls(gui, layers, on_layers)

    def update_plots(self, history: StabilityHistory, threshold: float) -> None:
        if len(history) < 2:
            return
        self.margin_plot.data = history.margins(threshold)
        self.force_plot.data = history.foot_forces()
        self.gait_plot.data = history.gait_timeline()


def add_view_controls(gui: viser.GuiApi, layers: Layers, on_layers: Callable[[], None]) -> None:
    """Toggles of the shared scene's layers (they change what every browser sees)."""
    with gui.add_folder("View (shared)", order=50, expand_by_default=False):
        toggles = {
            "terrain": "terrain surface", "point_cloud": "raw point cloud", "support": "support polygon",
            "zmp": "ZMP (measured red, predicted orange)", "cog": "COG projection", "forces": "foot forces",
            "swing": "planned swing paths", "lidar": "LIDAR points",
        }  # fmt: skip
        for attr, label in toggles.items():
            box = gui.add_checkbox(label, initial_value=getattr(layers, attr))

            @box.on_update
            def _(event: viser.GuiEvent, attr: str = attr) -> None:
                setattr(layers, attr, event.target.value)
                on_layers()

        coloring = gui.add_dropdown("colour terrain by", ("height", "traversability"), initial_value="height")

        @coloring.on_update
        def _(event: viser.GuiEvent) -> None:
            layers.terrain_coloring = event.target.value
            on_layers()


class OperatorPanel:
    """One browser tab's controls (client GUI). ``jobs`` runs work on the console's worker thread."""

    def __init__(
        self,
        client: viser.ClientHandle,
        operator: Operator,
        console: Any,
    ) -> None:
        self.client = client
        self.operator = operator
        self.console = console
        self._control_text = ""
        self._reflected_gait: str | None = None
        self.notices = Notices(client.add_notification)
        gui = client.gui
        estop = gui.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP, order=0,
                               hint="freeze the robot (any operator may; hotkey X)")  # fmt: skip
        estop.on_click(lambda _: operator.send("estop"))
        self.control = gui.add_markdown(f"you are **{operator.operator_id}**", order=1)
        with gui.add_folder("Control", order=2):
            take = gui.add_button_group("lease", ("Take control", "Release", "Reset robot"))

            @take.on_click
            def _(event: viser.GuiEvent) -> None:
                choice = event.target.value
                if choice == "Take control":
                    operator.send("lease", action="acquire")
                elif choice == "Release":
                    operator.stop()
                    operator.send("lease", action="release")
                else:
                    self._reset()

            self.record = gui.add_button("Record", icon=viser.Icon.PLAYER_RECORD,
                                         hint="record everything that crosses the protocol to an MCAP file in "
                                         "the backend's recording folder (Foxglove opens it; hexapod replay "
                                         "serves it)")  # fmt: skip
            self.record_answer = gui.add_markdown("")  # the backend's answer to this tab's last record request
            self._recording: dict[str, Any] | None = None

            @self.record.on_click
            def _(_: viser.GuiEvent) -> None:
                operator.send("record", action="stop" if self._recording is not None else "start")

        tabs = gui.add_tab_group(order=20)
        with tabs.add_tab("Drive", viser.Icon.STEERING_WHEEL):
            self.drive = DriveTab(gui, operator, self.notify)
        with tabs.add_tab("Gait", viser.Icon.WALK):
            self._build_gait(gui)
        with tabs.add_tab("Terrain", viser.Icon.MOUNTAIN):
            self.terrain = TerrainTab(gui, self, console)
        with tabs.add_tab("Push", viser.Icon.ARROW_BIG_RIGHT):
            self._build_push(gui)
        with tabs.add_tab("Scenario", viser.Icon.PLAYER_PLAY):
            self._build_scenario(gui)

    @property
    def follow(self) -> bool:
        return self.drive.follow

    def _reset(self) -> None:
        """Reset at once when the robot stands near the origin; otherwise ask first (it will be moved)."""
        state = self.console.state
        x, y = state["body"]["pos_m"][:2] if state is not None else (0.0, 0.0)
        yaw = yaw_of(state["body"]["quat_wxyz"]) if state is not None else 0.0
        if math.hypot(x, y) <= RESET_CONFIRM_M and abs(yaw) < RESET_CONFIRM_RAD:
            self.operator.send("reset")
            return
        gui = self.client.gui
        with gui.add_modal("Reset the robot?") as modal:
            gui.add_markdown(f"The robot stands at x {x:.2f}, y {y:.2f} m, heading {math.degrees(yaw):.0f} deg. "
                             "Reset moves it back to the origin, standing, and clears the e-stop.")  # fmt: skip
            confirm = gui.add_button("Reset and move the robot", color="red")
            cancel = gui.add_button("Cancel", color="gray")

            @confirm.on_click
            def _(_: viser.GuiEvent) -> None:
                self.operator.send("reset")
                modal.close()

            cancel.on_click(lambda _: modal.close())

    # ------------------------------------------------------------ gait

    def _build_gait(self, gui: viser.GuiApi) -> None:
        self._gait_gui = gui
        self.gait = gui.add_dropdown("gait", ("tripod",), initial_value="tripod", hint="from the backend's config")
        self.gait_note = gui.add_markdown("")
        self.gait_answer = gui.add_markdown("")  # the backend's answer to this tab's last gait or params request
        self._gait_defaults: dict[str, dict[str, float]] = {}
        self._params: dict[str, viser.GuiSliderHandle] = {}
        self._params_folder = gui.add_folder("Parameters")
        apply = gui.add_button("Apply parameters")
        self._apply_params = apply

        @self.gait.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None:  # a person picked it, not the loop reflecting the state
                self.operator.send("gait", gait=self._gait_value(self.gait.value))

        @apply.on_click
        def _(_: viser.GuiEvent) -> None:
            self.operator.send("params", **{k: round(s.value, 6) for k, s in self._params.items()})

    def _gait_value(self, option: str) -> str:
        return option.split(" ", 1)[0]

    def set_config(self, config: dict[str, Any]) -> None:
        """Gait choices and parameter sliders from the backend's ``config`` (again after a restart)."""
        gaits = config.get("gaits", {})
        options = tuple(f"{name} ({info.get('label', '')})".strip() for name, info in gaits.items()) or ("tripod",)
        self.gait.options = options
        known = {"tripod", "quadruped", "one-by-one", "stairs", "carry-one", "carry-two", "auto"}
        missing = sorted(known - set(gaits))
        self.gait_note.content = f"not in this backend yet: {', '.join(missing)}" if missing else ""
        self._gait_defaults = {name: dict(info.get("defaults") or {}) for name, info in gaits.items()}
        self._reflected_gait = None  # show the sliders of the gait walked now, from these defaults
        bounds = config.get("gait_param_bounds", {})
        if set(bounds) != set(self._params):
            for slider in self._params.values():
                slider.remove()
            self._params = {}
            with self._params_folder:
                for name, b in bounds.items():
                    label = f"{name.rsplit('_', 1)[0].replace('_', ' ')} [{b.get('unit', '')}]"
                    self._params[name] = self._gait_gui.add_slider(
                        label, min=b["min"], max=b["max"], step=b["step"], initial_value=b["default"]
                    )
        terrain_ok = bool(config.get("terrain_upload"))
        self.terrain.upload.disabled = False  # always try: the backend's reply says whether it can
        self.terrain.terrain_note.content = "" if terrain_ok else f"note: {NO_TERRAIN_UPLOAD} yet; uploads are refused."
        self.terrain.lidar.disabled = not config.get("lidar_scan")
        self.record.disabled = not config.get("record_toggle")
        self.record_answer.content = "" if config.get("record_toggle") else f"note: {NO_RECORD_TOGGLE}"

    def reflect_gait(self, operator_gait: str, walked_gait: str | None = None) -> None:
        """Show the gait the operators asked for when it changes on the backend (not fighting a fresh pick),
        and the parameters of the gait walked (auto: the one it chose) on the sliders. The backend sets a gait's
        defaults when it switches to it."""
        key = f"{operator_gait}/{walked_gait}"
        if key == self._reflected_gait:
            return
        self._reflected_gait = key
        match = next((o for o in self.gait.options if self._gait_value(o) == operator_gait), None)
        if match is not None and match != self.gait.value:
            self.gait.value = match
        shown = walked_gait if operator_gait == "auto" and walked_gait else operator_gait
        for name, value in self._gait_defaults.get(shown, {}).items():
            slider = self._params.get(name)
            if slider is not None and isinstance(value, (int, float)):
                slider.value = min(max(float(value), slider.min), slider.max)

    # ------------------------------------------------------------ push

    def _build_push(self, gui: viser.GuiApi) -> None:
        direction = gui.add_dropdown("direction (robot frame)", tuple(PUSH_DIRECTIONS), initial_value="left")
        force = gui.add_slider("force [N]", 0.0, 1500.0, 10.0, 300.0)
        duration = gui.add_slider("duration [s]", 0.05, 2.0, 0.05, PUSH_DURATION_S)
        height = gui.add_dropdown("applied at", tuple(PUSH_HEIGHTS), initial_value="top of the body")
        push = gui.add_button("Push", color="orange", icon=viser.Icon.ARROW_BIG_RIGHT)

        @push.on_click
        def _(_: viser.GuiEvent) -> None:
            state = self.console.state
            yaw = yaw_of(state["body"]["quat_wxyz"]) if state is not None else 0.0
            angle = yaw + math.radians(PUSH_DIRECTIONS[direction.value])
            fields: dict[str, Any] = {
                "force_n": [round(force.value * math.cos(angle), 3), round(force.value * math.sin(angle), 3), 0.0],
                "duration_s": duration.value,
            }
            if PUSH_HEIGHTS[height.value] is not None:
                fields["point_body_m"] = PUSH_HEIGHTS[height.value]
            self.operator.send("push", **fields)

        forces = "/".join(f"{f:.0f}" for f in PAPER_FORCES_N)
        preset = gui.add_button(f"Paper pushes ({forces} N, 9 s apart)",
                                hint="the three pushes of paper 5.2 while you drive")  # fmt: skip
        preset.on_click(lambda _: self.console.start_sequence(self, walk=False))
        self.push_answer = gui.add_markdown("")  # the backend's answer to this tab's last push

    # ------------------------------------------------------------ scenario

    def _build_scenario(self, gui: viser.GuiApi) -> None:
        gui.add_markdown(
            "**Push recovery (paper 5.2)**: reset, tripod at 0.12 m/s, three 0.3 s pushes to the left at the "
            "top of the body (250, 400, 750 N, 9 s apart, each when tripod 1-3-5 supports), then halt."
        )
        run = gui.add_button("Run push recovery", icon=viser.Icon.PLAYER_PLAY)
        stop = gui.add_button("Stop scenario", color="gray")
        self.scenario_status = gui.add_markdown("not started")
        run.on_click(lambda _: self.console.start_sequence(self, walk=True))
        stop.on_click(lambda _: self.console.stop_sequence(self))

    # ------------------------------------------------------------ from the loop

    def show_control(self, state: dict[str, Any] | None, online: bool) -> None:
        recording = state.get("recording") if state else None
        label = "Record" if recording is None else "Stop recording"
        if label != self.record.label:
            self.record.label = label
        self._recording = recording
        me = self.operator.operator_id
        holder = state.get("lease_holder") if state else None
        if not online:
            text = f"you are **{me}**; backend offline"
        elif holder == me:
            text = f"you are **{me}**: **you hold control**"
        elif holder is None:
            text = f"you are **{me}**: control is free (your first command takes it)"
        else:
            text = f"you are **{me}**: **control is held by {holder}**; your commands are refused (e-stop excepted)"
        if text != self._control_text:
            self.control.content = text
            self._control_text = text

    def notify(self, line: str, color: str = "red", sticky: str | None = None) -> None:
        """A one-line notification (at most three show; see :mod:`console.notices`)."""
        self.notices.post(line, color=color, sticky=sticky)

    def answer(self, command: str, line: str, ok: bool) -> None:
        """The backend's answer to a request, shown where the operator made it (gait, params, push, terrain)."""
        text = one_line(line, 160) if ok else f"**refused:** {one_line(line, 160)}"
        if command in ("gait", "params"):
            self.gait_answer.content = text
        elif command == "push":
            self.push_answer.content = text
        elif command == "terrain":
            self.terrain.show_outcome(text, "")
        elif command == "record":
            self.record_answer.content = text
