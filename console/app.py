"""The operator console: a viser server, one Zenoh link to the robot, and the loop between them.

Threads: Zenoh callbacks (inside :class:`~backend.wire.client.RobotClient`) store the newest
state and events; viser callbacks record intents in each tab's
:class:`~console.operator.Operator` or enqueue jobs; one worker thread runs the
blocking queries (config, description, map, terrain upload); one loop thread
(:meth:`Console.run`) is the single writer of the scene and the panels and the
only sender of commands. It poses the scene at ``SCENE_HZ`` inside
``server.atomic()`` and redraws plots at ``PLOT_HZ``.

The console is a gateway: it sends for each tab under its own Zenoh name,
``cmd/<console>/<tab user>/<name>``, and the backend names the tab
"<user> via <console>". With ``access.accounts`` each tab logs in first
(:mod:`console.login`) and its user is the login; without, tabs are
``console-<n>`` and the page may be served on loopback only.
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from backend.wire.client import QueryError, RobotClient
from backend.wire.link import LinkOptions
from backend.wire.protocol import ProtocolError, sender_identity
from console import viser_events
from console.accounts import Login
from console.alerts import link_problem, overlay_html
from console.camera import CameraFollow
from console.history import StabilityHistory
from console.operator import Operator
from console.panels import OperatorPanel, SharedPanel, add_view_controls
from console.pushes import PushLog
from console.replay_panel import ReplayPanel
from console.scenario import PushSequence
from console.scene import RobotScene, Tint
from console.status import status_markdown
from console.tabs import NO_LOGIN, ConsoleAccess, TabLogins, check_host, gateway_problem
from console.terrain_loads import UPLOAD_TIMEOUT_S, TerrainLoads
from console.terrain_overlay import TerrainOverlay
from console.terrain_view import terrain_metrics_markdown
from console.web_guard import guarded_server

SCENE_HZ = 30.0
# This loop, viser's sender and Zenoh's callbacks take turns on the GIL this often (Python's default is 5 ms):
# kept waiting, the sender sends two poses in one frame (ten pages: 28.6-29.1 frames/s each at 5 ms, 29.1-29.8
# at 1 ms; docs/performance.md).
GIL_SWITCH_S = 0.001
PLOT_HZ = 5.0  # 3 charts of up to 400 points a series (console.history.PLOT_POINTS): ~0.27 MB/s to each browser
STATUS_HZ = 4.0
REFRESH_RETRY_S = 3.0
EVENT_LOG_LINES = 8
LOOP_FAULT_REPEAT_S = 10.0
NOTIFY_KINDS = {"adapt": "yellow", "reset": "blue"}  # for every tab; e-stops stay up until the reset
ANSWERED = ("gait", "params", "push", "terrain", "record")  # requests whose answer shows where the operator made them
ANSWERED_BY_EVENT = ("gait", "params", "push", "record")  # accepted: their event (loads: their own reply)
MIN_MARGIN_WINDOW_S = 2.0

log = logging.getLogger(__name__)


class Console:
    """``with Console(link, "hexapod", port=8080) as console: console.run(stop_event)``."""

    def __init__(self, link: LinkOptions, robot_id: str = "hexapod", *, host: str = "127.0.0.1",
                 port: int = 8080, access: ConsoleAccess = NO_LOGIN) -> None:  # fmt: skip
        check_host(host, access)
        self.access = access
        self.history = StabilityHistory()
        self.robot = RobotClient(link, robot_id, operator="console", on_state=self.history.append)
        viser_events.install()  # before the server makes its message buffers
        try:
            self.server = guarded_server(host, port, extra_origins=access.extra_origins, label="hexapod console",
                                         verbose=False)  # fmt: skip
        except BaseException:
            self.robot.close()
            raise
        self.host, self.port = host, self.server.get_port()
        self.scene = RobotScene(self.server)
        self.shared = SharedPanel(self.server, self.scene.layers, self._layers_changed,
                                  view_controls=access.accounts is None)  # fmt: skip
        self.replay = ReplayPanel(self.server, self.post, self.robot.replay_control)  # shown against a replay
        self._gateway_note: str | None = None  # why the backend will not hear this console's tabs, if it will not
        self.config: dict[str, Any] = {}
        self.terrain_map: dict[str, Any] = {"kind": "flat"}
        self._panels: dict[int, OperatorPanel] = {}
        self._sequences: dict[int, PushSequence] = {}
        self._departed: list[Operator] = []
        self._lock = threading.Lock()
        self._jobs: queue.Queue[Callable[[], None] | None] = queue.Queue()
        self._inbox: queue.Queue[Callable[[], None]] = queue.Queue()
        self._worker = threading.Thread(target=self._work, name="console-queries", daemon=True)
        self._worker.start()
        self._layers_dirty = False
        self._was_online = False
        self._have_robot = False
        self._refresh_pending = False
        self._last_refresh_s = -np.inf
        self._last_event: dict | None = None
        self._event_lines: list[str] = []
        self._camera = CameraFollow()
        self.overlay = TerrainOverlay(self.server.scene)
        self.pushes = PushLog()
        self._alert: tuple[str | None, bool] = (None, False)  # the link problem and e-stop shown now
        self.loads = TerrainLoads(self)
        self.scene_update_cpu_s = 0.0
        self.loop_faults = 0  # exceptions the loop logged and outlived (_loop_fault)
        self._fault_lines: dict[str, float] = {}
        self._lidar_seen = 0
        accounts = access.accounts
        self.tabs = None if accounts is None else TabLogins(accounts, self._inbox.put, self._open_operator,
                                                            self._detach)  # fmt: skip
        self.server.on_client_connect(self._client_connected)
        self.server.on_client_disconnect(self._client_disconnected)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def state(self) -> dict[str, Any] | None:
        return self.robot.state

    @property
    def last_upload(self) -> dict[str, Any] | None:
        """The last terrain load's figures (for tests and benchmarks)."""
        return self.loads.last_upload

    def submit(self, job: Callable[[], None]) -> None:
        """Run ``job`` on the worker thread (blocking queries)."""
        self._jobs.put(job)

    def post(self, action: Callable[[], None]) -> None:
        """Run ``action`` on the console loop (the single writer of scene and panels)."""
        self._inbox.put(action)

    def panels(self) -> list[OperatorPanel]:
        """The connected operators' panels (console loop)."""
        return list(self._panels.values())

    @staticmethod
    def metrics_markdown(terrain_map: dict[str, Any]) -> str:
        return terrain_metrics_markdown(terrain_map)

    def __enter__(self) -> Console:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._jobs.put(None)
        self._worker.join(timeout=UPLOAD_TIMEOUT_S)  # a load under way finishes
        self.server.stop()
        self.robot.close()

    # ------------------------------------------------------------ viser callbacks (record only)

    def _client_connected(self, client: viser.ClientHandle) -> None:
        if self.tabs is not None:
            self.tabs.ask(client)  # the tab's controls come once it logs in
            return
        panel = self._operator_panel(client, f"console-{client.client_id}")
        self._inbox.put(lambda: self._attach(panel))

    def _operator_panel(self, client: viser.ClientHandle, user: str) -> OperatorPanel:
        return OperatorPanel(client, Operator(sender_identity(self.robot.operator, user), user=user), self)

    def _open_operator(self, client: viser.ClientHandle, login: Login) -> None:
        """Loop thread: a tab logged in as an operator gets its controls and the shared view toggles."""
        self._attach(self._operator_panel(client, login.name))
        add_view_controls(client.gui, self.scene.layers, self._layers_changed)

    def _attach(self, panel: OperatorPanel) -> None:
        if self.config:
            panel.set_config(self.config)
        panel.terrain.metrics.content = terrain_metrics_markdown(self.terrain_map)
        panel.terrain.show_world(self.overlay.start_poses, self.overlay.roi_m, None)
        self._panels[panel.client.client_id] = panel
        self._alert_panel(panel)

    def _client_disconnected(self, client: viser.ClientHandle) -> None:
        def detach() -> None:
            if self.tabs is not None:
                self.tabs.forget(client.client_id)
            self._detach(client.client_id)

        self._inbox.put(detach)

    def _detach(self, client_id: int) -> None:
        panel = self._panels.pop(client_id, None)
        self._sequences.pop(client_id, None)
        if panel is not None:
            panel.operator.stop()
            self._departed.append(panel.operator)

    def _layers_changed(self) -> None:
        self._layers_dirty = True

    def upload_terrain(
        self, panel: OperatorPanel, name: str, content: bytes, start: dict[str, float] | None = None
    ) -> None:
        """Send a file to the backend's terrain queryable (on the worker thread); the page shows the outcome.
        ``start``: x_m, y_m, yaw_rad where the robot is stood on it (default: the best start pose found)."""
        self.loads.upload(panel, name, content, start)

    def reload_terrain(self, panel: OperatorPanel, *, start: dict[str, float] | None = None,
                       roi: tuple[float, float, float, float] | None = None) -> None:  # fmt: skip
        """The last file sent again, with the operator's start pose or ROI."""
        self.loads.reload(panel, start, roi)

    def picked(self, tab: Any, origin: tuple[float, float, float], direction: tuple[float, float, float]) -> None:
        """A click on the terrain while a tab picks a start or an ROI centre (viser callback: enqueues)."""
        self.loads.picked(tab, origin, direction)

    def start_sequence(self, panel: OperatorPanel, *, walk: bool) -> None:
        sequence = PushSequence(walk_mps=None) if not walk else PushSequence()
        self._inbox.put(lambda: self._sequences.__setitem__(panel.client.client_id, sequence))

    def stop_sequence(self, panel: OperatorPanel) -> None:
        def stop() -> None:
            sequence = self._sequences.pop(panel.client.client_id, None)
            if sequence is not None and sequence.walk_mps is not None:
                panel.operator.send("velocity", vx_mps=0.0, vy_mps=0.0, yaw_rate_rad_s=0.0)
            panel.scenario_status.content = "stopped"

        self._inbox.put(stop)

    # ------------------------------------------------------------ worker thread (blocking queries)

    def _work(self) -> None:
        while (job := self._jobs.get()) is not None:
            try:
                job()
            except Exception:
                log.exception("console job failed")

    def _refresh(self) -> None:
        """Ask config, description and map (at start and after the backend comes back)."""
        try:
            config = self.robot.query("config")
            description = self.robot.query("description")
            terrain_map = self.robot.query("map")
            gateway_note = gateway_problem(self.robot.operator, self.robot.access())
        except (QueryError, ProtocolError) as err:
            log.warning("backend queries failed: %s", err)
            self._inbox.put(lambda: setattr(self, "_refresh_pending", False))
            return

        def apply() -> None:
            self.config = config
            self.replay.show(config.get("replay"))
            with self.server.atomic():
                self.scene.set_robot(description)
                self.scene.set_terrain(terrain_map)
                self.loads.draw_overlay(terrain_map.get("overview"), terrain_map.get("start_poses") or [], terrain_map)
            self.terrain_map = terrain_map
            self._have_robot = True
            self._refresh_pending = False
            self._gateway_note = gateway_note
            for panel in self._panels.values():
                panel.set_config(config)
                panel.terrain.metrics.content = terrain_metrics_markdown(terrain_map)
                panel.terrain.show_world(terrain_map.get("start_poses") or [], terrain_map.get("roi_m"), None)

        self._inbox.put(apply)

    # ------------------------------------------------------------ the loop (single writer, single sender)

    def run(self, stop: threading.Event) -> None:
        """The loop, until ``stop``; meanwhile the process's GIL switch interval is GIL_SWITCH_S."""
        before = sys.getswitchinterval()
        sys.setswitchinterval(GIL_SWITCH_S)
        try:
            self._loop(stop)
        finally:
            sys.setswitchinterval(before)

    def _loop(self, stop: threading.Event) -> None:
        period = 1.0 / SCENE_HZ
        next_plot = next_status = 0.0
        last_state: dict[str, Any] | None = None
        next_tick = time.monotonic()
        while not stop.is_set():
            try:
                now = time.monotonic()
                self._drain_inbox()
                online = self.robot.online
                if online and (not self._was_online or not self._have_robot):
                    if not self._refresh_pending and now - self._last_refresh_s > REFRESH_RETRY_S:
                        self._refresh_pending, self._last_refresh_s = True, now
                        self._jobs.put(self._refresh)
                if not online and self._was_online:
                    self._have_robot = False
                    for panel in self._panels.values():
                        panel.operator.stop()
                self._was_online = online
                state = self.robot.state
                self._show_alerts(state, online, now >= next_status)
                if state is not None and state is not last_state and self._have_robot:
                    t0 = time.thread_time()
                    lidar = None
                    if self.robot.lidar_messages != self._lidar_seen:
                        self._lidar_seen, lidar = self.robot.lidar_messages, self.robot.lidar_points()
                    with self.server.atomic():
                        self.scene.update(state, lidar)
                        push = self.pushes.acting(state["t_s"])
                        cog, body = state["stability"].get("cog_m"), state["body"]
                        arrow = None if push is None else push.arrow(body["pos_m"], body["quat_wxyz"], cog)
                        self.scene.show_push(arrow)
                        self._camera.update(self._panels, body["pos_m"])
                    # out now: viser holds a batch up to 1/60 s, and on a busy machine merges two poses into one frame
                    self.server.flush()
                    self.scene_update_cpu_s += time.thread_time() - t0
                    last_state = state
                    self._reflect(state)
                self._send_commands(now, state, online)
                self._handle_events()
                if self._layers_dirty:
                    self._layers_dirty = False
                    with self.server.atomic():
                        self.scene.apply_layers()
                if now >= next_plot:
                    next_plot = now + 1.0 / PLOT_HZ
                    self.shared.update_plots(self.history, float(self.config.get("margin_threshold", 0.25)))
                if now >= next_status:
                    next_status = now + 1.0 / STATUS_HZ
                    self._update_status(state, online)
            except Exception as err:  # a library's fault must not end the operators' console
                self._loop_fault(err)
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            else:
                next_tick = time.monotonic()

    def _loop_fault(self, err: Exception) -> None:
        """One line in the log for an exception in the loop (each message at most every LOOP_FAULT_REPEAT_S);
        the loop carries on with its next tick."""
        self.loop_faults += 1
        line = f"console loop: {type(err).__name__}: {err} (the loop carries on)"
        now = time.monotonic()
        if now - self._fault_lines.get(line, -LOOP_FAULT_REPEAT_S) >= LOOP_FAULT_REPEAT_S:
            if len(self._fault_lines) > 100:  # messages that differ each time: forget the old ones
                self._fault_lines.clear()
            self._fault_lines[line] = now
            log.error(line)

    def _drain_inbox(self) -> None:
        while True:
            try:
                action = self._inbox.get_nowait()
            except queue.Empty:
                return
            action()

    def _reflect(self, state: dict[str, Any]) -> None:
        for panel in self._panels.values():
            panel.reflect_gait(state.get("operator_gait", state["gait"]), state["gait"])

    def _show_alerts(self, state: dict[str, Any] | None, online: bool, refresh_text: bool) -> None:
        """Banner over the view, robot tint, drive controls and sticky notices from the link and the e-stop:
        at once when either changes, the banner's figures at the status rate."""
        problem = link_problem(online, state, self.robot.state_age_s)
        estop = bool(state and state.get("estop")) and problem is None
        shown_problem, shown_estop = self._alert
        changed = (problem is None) != (shown_problem is None) or estop != shown_estop
        if not changed and not (refresh_text and problem != shown_problem):
            return
        self._alert = (problem, estop)
        self.shared.banner.content = overlay_html(problem, estop)
        if not changed:
            return
        with self.server.atomic():
            self.scene.set_tint(Tint.GREY if problem is not None else Tint.ESTOP if estop else Tint.NORMAL)
        for panel in self._panels.values():
            self._alert_panel(panel)

    def _alert_panel(self, panel: OperatorPanel) -> None:
        problem, estop = self._alert
        panel.drive.block(problem)
        if problem is None:
            panel.notices.clear("link")
        elif self.robot.state is not None:  # lost, not "not yet there"
            panel.notify(problem.split(" (", 1)[0], color="gray", sticky="link")
        if estop:
            panel.notify("E-STOP ENGAGED: motion frozen; Reset robot clears it", sticky="estop")
        else:
            panel.notices.clear("estop")

    def _send_commands(self, now: float, state: dict[str, Any] | None, online: bool) -> None:
        holder = state.get("lease_holder") if state else None
        for operator in self._departed:
            if online and holder == operator.operator_id:
                self._send(None, operator.user, "velocity", {"vx_mps": 0.0})
                self._send(None, operator.user, "lease", {"action": "release"})
        self._departed.clear()
        for client_id, panel in list(self._panels.items()):
            sequence = self._sequences.get(client_id)
            if sequence is not None and state is not None and online:
                for command in sequence.update(state):
                    panel.operator.send(command.name, **command.fields)
                if sequence.done:
                    del self._sequences[client_id]
                    panel.scenario_status.content = sequence.progress(state)
            commands = panel.operator.tick(now, holder)
            if not online:
                continue
            for command in commands:
                self._send(panel, panel.operator.user, command.name, dict(command.fields))

    def _send(self, panel: OperatorPanel | None, user: str, name: str, fields: dict[str, Any]) -> None:
        """Send for one of the console's users (``cmd/<console>/<user>/<name>``)."""
        if name == "velocity":
            fields["stamp_s"] = time.time()
        try:
            self.robot.send(name, user=user, **fields)
        except ProtocolError as err:
            if panel is not None:
                panel.notify(f"{name} not sent: {err}")
                if name in ANSWERED:
                    panel.answer(name, f"not sent: {err}", ok=False)
            return
        if name == "push" and panel is not None:
            self.pushes.sent(panel.operator.operator_id, fields)

    def _handle_events(self) -> None:
        events = self.robot.events()
        if not events or events[-1] is self._last_event:
            return
        start = 0
        if self._last_event is not None:
            for i in range(len(events) - 1, -1, -1):
                if events[i] is self._last_event:
                    start = i + 1
                    break
        fresh = events[start:]
        self._last_event = events[-1]
        by_operator = {p.operator.operator_id: p for p in self._panels.values()}
        for event in fresh:
            kind, message = event["kind"], event.get("message", "")
            who = event.get("operator")
            self._event_lines.append(f"`{event.get('t_s', 0):7.2f}` **{kind}**" + (f" ({who})" if who else "")
                                     + f": {message}")  # fmt: skip
            if kind == "terrain" and event.get("stage"):
                self.loads.stage(event)
            command = event.get("command")
            # a terrain refusal's event is a short line (the reason went to its sender alone): the console's own
            # upload shows the reason from its reply (console.terrain_loads), so the event answers nothing here
            if kind == "refused" and who in by_operator and command != "terrain":
                by_operator[who].notify(f"{command or 'command'} refused: {message.removeprefix(f'{command}: ')}")
                if command in ANSWERED:
                    by_operator[who].answer(command, message.removeprefix(f"{command}: "), ok=False)
            elif kind == command and kind in ANSWERED_BY_EVENT and who in by_operator:
                by_operator[who].answer(command, message, ok=True)
            if kind == "push":
                self.pushes.accepted(event)
            elif kind == "reset":
                with self.server.atomic():
                    self.scene.clear_trails()
                self.pushes.active = None
            if kind in NOTIFY_KINDS:
                for panel in self._panels.values():
                    panel.notify(f"{kind}: {message}", color=NOTIFY_KINDS[kind])
        self._event_lines = self._event_lines[-EVENT_LOG_LINES:]
        self.shared.events.content = "  \n".join(reversed(self._event_lines))

    def _update_status(self, state: dict[str, Any] | None, online: bool) -> None:
        if self.tabs is not None:
            self.tabs.expire(time.monotonic())
        text = status_markdown(state, online, self.robot.state_age_s, self.history.min_margin(MIN_MARGIN_WINDOW_S))
        if self._gateway_note is not None:
            text += f"  \n**{self._gateway_note}**"
        if text != self.shared.status.content:
            self.shared.status.content = text
        for client_id, panel in self._panels.items():
            panel.show_control(state, online)
            sequence = self._sequences.get(client_id)
            if sequence is not None:
                panel.scenario_status.content = sequence.progress(state)


def run_console(link: LinkOptions, robot_id: str, host: str, port: int, stop: threading.Event,
                access: ConsoleAccess = NO_LOGIN) -> int:  # fmt: skip
    check_host(host, access)  # before opening anything
    with Console(link, robot_id, host=host, port=port, access=access) as console:
        print(f"hexapod console for robot {robot_id!r}: open {console.url} (Ctrl-C stops)", flush=True)
        console.run(stop)
    return 0
