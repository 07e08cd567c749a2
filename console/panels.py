"""The console's panels: shared read-outs (status, plots, view) and each operator's own controls.

Callbacks here only record intents (in the tab's :class:`~console.operator.Operator`)
or enqueue jobs for the console; the console loop sends, queries and redraws.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from console.geometry import yaw_of
from console.history import StabilityHistory
from console.operator import KEYS, Motion, Operator, Velocity
from console.scenario import PAPER_FORCES_N, PUSH_DURATION_S, PUSH_POINT_BODY_M
from console.scene import Layers
from console.terrain_panel import TerrainTab

LEG_COLORS = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4")
PUSH_DIRECTIONS = {"left": 90.0, "right": -90.0, "forward": 0.0, "backward": 180.0}
PUSH_HEIGHTS = {"top of the body": list(PUSH_POINT_BODY_M), "centre of mass": None}
DRIVE_BUTTONS = (
    ("Forward", Motion.FORWARD, "W"), ("Back", Motion.BACKWARD, "S"), ("Left", Motion.LEFT, "A"),
    ("Right", Motion.RIGHT, "D"), ("Turn left", Motion.TURN_LEFT, "Q"), ("Turn right", Motion.TURN_RIGHT, "E"),
)  # fmt: skip
NO_TERRAIN_UPLOAD = "terrain upload is not available in this backend"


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


def _clock_line(state: dict[str, Any], rtf: float | None) -> str:
    """Simulated time and the real-time factor, with a warning while the backend runs slower than real time."""
    if rtf is None:
        return f"sim time {state['t_s']:.1f}"
    line = f"sim time **{state['t_s']:.1f} s** | RTF **{rtf:.2f}**"
    if state.get("slow"):
        line += f" | **SLOW: {state.get('late_ticks', 0.0) * 100:.0f} % of ticks late**"
    return line


def status_markdown(state: dict[str, Any] | None, online: bool, age_s: float) -> str:
    if not online:
        return "**backend: OFFLINE** (no liveliness token; the console reconnects when it is back)"
    if state is None:
        return "**backend: online**, waiting for state..."
    s = state["stability"]
    rtf = state.get("rtf")
    holder = state.get("lease_holder") or "nobody"
    stale = f" (state {age_s:.1f} s old)" if age_s > 1.0 else ""
    gait = state["gait"] + (f" (adapting; asked {state['operator_gait']})" if state.get("adapting") else "")
    x, y, zb = state["body"]["pos_m"]
    lines = [
        f"**backend: online**{stale} | **E-STOP ENGAGED**" if state["estop"] else f"**backend: online**{stale}",
        _clock_line(state, rtf),
        f"gait **{gait}** | speed {state['speed_mps']:.2f} m/s",
        f"margin **{s['margin']:.2f}** (predicted {s['margin_predicted']:.2f})",
        f"body x {x:.2f} y {y:.2f} z {zb:.2f} m",
        f"control held by **{holder}**",
    ]
    return "  \n".join(lines)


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
        self.follow = False
        self._control_text = ""
        self._reflected_gait: str | None = None
        self._shown: dict[tuple[str, str], float] = {}  # notification -> until when it shows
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
                    operator.send("reset")

        tabs = gui.add_tab_group(order=20)
        with tabs.add_tab("Drive", viser.Icon.STEERING_WHEEL):
            self._build_drive(gui)
        with tabs.add_tab("Gait", viser.Icon.WALK):
            self._build_gait(gui)
        with tabs.add_tab("Terrain", viser.Icon.MOUNTAIN):
            self.terrain = TerrainTab(gui, self, console)
        with tabs.add_tab("Push", viser.Icon.ARROW_BIG_RIGHT):
            self._build_push(gui)
        with tabs.add_tab("Scenario", viser.Icon.PLAYER_PLAY):
            self._build_scenario(gui)
        self._build_hotkeys(gui)

    # ------------------------------------------------------------ drive

    def _build_drive(self, gui: viser.GuiApi) -> None:
        op = self.operator
        gui.add_markdown("Hold a button (or key W A S D Q E) to walk; release to stop. Space stops.")
        for label, motion, key in DRIVE_BUTTONS:
            button = gui.add_button(f"{label} ({key})", hint=f"hold to walk; key {key}")
            button.on_hold(lambda _, m=motion: op.hold(m, time.monotonic()), callback_hz=10.0)
            button.on_click(lambda _, m=motion: op.release(m))  # a click ends on release
        stop = gui.add_button("Stop (space)", color="gray")
        stop.on_click(lambda _: op.stop())
        with gui.add_folder("Speeds", expand_by_default=False):
            speed = gui.add_slider("forward [m/s]", 0.0, 0.2, 0.01, op.settings.speed_mps)
            side = gui.add_slider("sideways [m/s]", 0.0, 0.12, 0.01, op.settings.side_speed_mps)
            turn = gui.add_slider("turn [rad/s]", 0.0, 0.6, 0.05, op.settings.yaw_rate_rad_s)

            def speeds_changed(_: viser.GuiEvent) -> None:
                op.settings.speed_mps = speed.value
                op.settings.side_speed_mps = side.value
                op.settings.yaw_rate_rad_s = turn.value

            for handle in (speed, side, turn):
                handle.on_update(speeds_changed)
        with gui.add_folder("Cruise", expand_by_default=False):
            gui.add_markdown("Streams this velocity at 20 Hz while on.")
            vx = gui.add_slider("vx [m/s]", -0.2, 0.2, 0.01, 0.1)
            vy = gui.add_slider("vy [m/s]", -0.12, 0.12, 0.01, 0.0)
            wz = gui.add_slider("yaw rate [rad/s]", -0.6, 0.6, 0.05, 0.0)
            cruise = gui.add_checkbox("cruise on", False)
            self.cruise = cruise

            def cruise_changed(_: viser.GuiEvent) -> None:
                op.settings.latched = Velocity(vx_mps=vx.value, vy_mps=vy.value, yaw_rate_rad_s=wz.value)
                op.set_latched(cruise.value)

            for handle in (vx, vy, wz, cruise):
                handle.on_update(cruise_changed)
        follow = gui.add_checkbox("camera follows the robot", False)

        @follow.on_update
        def _(_: viser.GuiEvent) -> None:
            self.follow = follow.value

    def _build_hotkeys(self, gui: viser.GuiApi) -> None:
        op = self.operator
        for key, motion in KEYS.items():
            cmd = gui.add_command(f"Walk {motion.name.lower().replace('_', ' ')}", hotkey=key)  # type: ignore[arg-type]
            cmd.on_trigger(lambda _, k=key: op.key(k, time.monotonic()))
        gui.add_command("Stop walking", hotkey="space").on_trigger(lambda _: op.stop())
        gui.add_command("E-stop", hotkey="X").on_trigger(lambda _: op.send("estop"))

    # ------------------------------------------------------------ gait

    def _build_gait(self, gui: viser.GuiApi) -> None:
        self._gait_gui = gui
        self.gait = gui.add_dropdown("gait", ("tripod",), initial_value="tripod", hint="from the backend's config")
        self.gait_note = gui.add_markdown("")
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

    def reflect_gait(self, operator_gait: str) -> None:
        """Show the gait the operators asked for when it changes on the backend (not fighting a fresh pick)."""
        if operator_gait == self._reflected_gait:
            return
        self._reflected_gait = operator_gait
        match = next((o for o in self.gait.options if self._gait_value(o) == operator_gait), None)
        if match is not None and match != self.gait.value:
            self.gait.value = match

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

    def notify(self, title: str, body: str, color: str = "red", seconds: float = 6.0) -> None:
        """A notification, unless the same one is already showing (a refused 30 Hz stream is one message)."""
        now = time.monotonic()
        if self._shown.get((title, body), -math.inf) > now:
            return
        self._shown = {k: t for k, t in self._shown.items() if t > now}
        self._shown[(title, body)] = now + seconds
        self.client.add_notification(title, body, color=color, auto_close_seconds=seconds)  # type: ignore[arg-type]
