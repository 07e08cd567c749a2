"""One tab's Drive controls: hold-to-walk buttons and keys, speeds, cruise, camera follow, keyboard help.

Callbacks only record intents in the tab's :class:`~console.operator.Operator`. A
button's release is its click (pointer-up); a key's release comes from the page's
key-up hook (:data:`console.alerts.KEY_RELEASE_HTML`) as the hotkey
``RELEASE_MODIFIER`` + key; either ends that motion at once, and the console
sends the zero velocity on its next tick (the backend then halts, landing the
swinging feet early). While the link is bad (:meth:`DriveTab.block`) the buttons
are disabled, the reason shows, and keys are refused with it.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import viser

from console.alerts import KEY_RELEASE_HTML, RELEASE_MODIFIER
from console.operator import KEYS, Motion, Operator, Velocity

DRIVE_BUTTONS = (
    ("Forward", Motion.FORWARD, "W"), ("Back", Motion.BACKWARD, "S"), ("Left", Motion.LEFT, "A"),
    ("Right", Motion.RIGHT, "D"), ("Turn left", Motion.TURN_LEFT, "Q"), ("Turn right", Motion.TURN_RIGHT, "E"),
)  # fmt: skip
KEY_HELP = """| key | does |
|---|---|
| W / S | walk forward / back while held |
| A / D | walk left / right while held |
| Q / E | turn left / right while held |
| space | stop walking |
| X | E-STOP |
| Ctrl+K | command palette (every command and hotkey) |

Letting go of a key or button stops the robot at once: the swinging feet land early."""


class DriveTab:
    """Built inside the tab's "Drive" tab; ``notify(line)`` shows a one-line notice in the tab."""

    def __init__(self, gui: viser.GuiApi, operator: Operator, notify: Callable[[str], None]) -> None:
        self.operator = operator
        self._notify = notify
        self.blocked: str | None = None
        self.follow = True
        op = operator
        gui.add_html(KEY_RELEASE_HTML)
        self.note = gui.add_markdown("Hold a button (or key W A S D Q E) to walk; let go to stop. Space stops.")
        self.buttons: list[viser.GuiButtonHandle] = []
        for label, motion, key in DRIVE_BUTTONS:
            button = gui.add_button(f"{label} ({key})", hint=f"hold to walk; key {key}")
            button.on_hold(lambda _, m=motion: self._hold(m), callback_hz=10.0)
            button.on_click(lambda _, m=motion: op.release(m))  # the click comes on pointer-up: the release
            self.buttons.append(button)
        gui.add_button("Stop (space)", color="gray").on_click(lambda _: op.stop())
        help_button = gui.add_button("Keyboard help", icon=viser.Icon.KEYBOARD, color="gray",
                                     hint="the drive keys and hotkeys")  # fmt: skip
        help_button.on_click(lambda event: self._show_help(event.client))
        follow = gui.add_checkbox("camera follows the robot", True)

        @follow.on_update
        def _(_: viser.GuiEvent) -> None:
            self.follow = follow.value

        self._build_speeds(gui)
        self._build_hotkeys(gui)

    def _build_speeds(self, gui: viser.GuiApi) -> None:
        op = self.operator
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
                if cruise.value and self.blocked is not None:
                    self._notify(f"cruise not started: {self.blocked}")
                    return
                op.set_latched(cruise.value)

            for handle in (vx, vy, wz, cruise):
                handle.on_update(cruise_changed)

    def _build_hotkeys(self, gui: viser.GuiApi) -> None:
        op = self.operator
        for key, motion in KEYS.items():
            name = motion.name.lower().replace("_", " ")
            gui.add_command(f"Walk {name}", hotkey=key).on_trigger(lambda _, k=key: self._key(k))  # type: ignore[arg-type]
            release = gui.add_command(f"Stop walking {name} (key released)", hotkey=key,  # type: ignore[arg-type]
                                      modifier=RELEASE_MODIFIER)  # fmt: skip
            release.on_trigger(lambda _, m=motion: op.release(m))
        gui.add_command("Stop walking", hotkey="space").on_trigger(lambda _: op.stop())
        gui.add_command("E-stop", hotkey="X").on_trigger(lambda _: op.send("estop"))
        gui.add_command("Keyboard help", hotkey="H").on_trigger(lambda event: self._show_help(event.client))

    def _hold(self, motion: Motion) -> None:
        if self.blocked is None:
            self.operator.hold(motion, time.monotonic())

    def _key(self, key: str) -> None:
        if self.blocked is not None:
            self._notify(f"not driving: {self.blocked}")
            return
        self.operator.key(key, time.monotonic())

    @staticmethod
    def _show_help(client: viser.ClientHandle | None) -> None:
        if client is None:
            return
        with client.gui.add_modal("Keyboard") as modal:
            client.gui.add_markdown(KEY_HELP)
            client.gui.add_button("Close").on_click(lambda _: modal.close())

    def block(self, reason: str | None) -> None:
        """Disable driving with ``reason`` shown (None: enable again). Called from the console loop."""
        if reason == self.blocked:
            return
        self.blocked = reason
        if reason is not None:
            self.operator.stop()
            if self.cruise.value:
                self.cruise.value = False
        for button in self.buttons:
            button.disabled = reason is not None
        self.note.content = (
            "Hold a button (or key W A S D Q E) to walk; let go to stop. Space stops."
            if reason is None
            else f"**driving disabled: {reason}**"
        )
