"""The console's pure read-outs: notices (one line, three at most, sticky), the link banner, the status's motion
and gait lines, the pushes drawn, the 2 s minimum margin and the robot's tint. No viser, no Zenoh."""

from __future__ import annotations

import math

import numpy as np
import pytest

from console.alerts import STALE_AFTER_S, link_problem, overlay_html
from console.history import StabilityHistory
from console.notices import AUTO_CLOSE_S, LINE_CHARS, MAX_SHOWN, Notices
from console.pushes import PushLog
from console.scene import ESTOP_RGB, GREY_RGB, Tint, tinted
from console.status import gait_label, motion_line, status_markdown


class FakeHandle:
    def __init__(self, log: list, title: str) -> None:
        self.log, self.title = log, title

    def remove(self) -> None:
        self.log.append(("removed", self.title))


class Screen:
    """Stands in for ``client.add_notification``, with a clock the test moves."""

    def __init__(self) -> None:
        self.now = 100.0
        self.log: list = []
        self.calls: list[dict] = []

    def add(self, title: str, body: str, **options) -> FakeHandle:
        self.calls.append({"title": title, "body": body, **options})
        return FakeHandle(self.log, title)


def _notices() -> tuple[Notices, Screen]:
    screen = Screen()
    return Notices(screen.add, clock=lambda: screen.now), screen


def test_notices_are_one_line_with_no_body_and_close_by_themselves():
    notices, screen = _notices()
    notices.post("gait refused: carry-two refused: the robot must stand still\nTraceback (most recent call)...")
    (call,) = screen.calls
    assert call["title"] == "gait refused: carry-two refused: the robot must stand still" and call["body"] == ""
    assert call["auto_close_seconds"] == AUTO_CLOSE_S
    notices.post("x" * 1500)
    assert len(screen.calls[-1]["title"]) == LINE_CHARS and screen.calls[-1]["title"].endswith("\u2026")
    screen.now += AUTO_CLOSE_S + 0.1
    assert notices.lines == []


def test_notices_never_show_more_than_three_and_drop_repeats():
    notices, screen = _notices()
    for _ in range(30):  # a refused 30 Hz stream is one notice
        notices.post("velocity refused: control is held by 'bob'")
    assert len(screen.calls) == 1
    notices.post("lost", sticky="link", color="gray")
    for k in range(5):
        notices.post(f"refusal {k}")
    assert len(notices.lines) == MAX_SHOWN and notices.lines[0] == "lost"  # the sticky one stays
    assert notices.lines[1:] == ["refusal 3", "refusal 4"]
    assert ("removed", "refusal 0") in screen.log


def test_notices_sticky_stays_until_cleared_and_is_shown_once():
    notices, screen = _notices()
    notices.post("E-STOP ENGAGED", sticky="estop")
    notices.post("E-STOP ENGAGED again", sticky="estop")
    assert len(screen.calls) == 1 and screen.calls[0]["auto_close_seconds"] is None
    screen.now += 10 * AUTO_CLOSE_S
    assert notices.lines == ["E-STOP ENGAGED"]
    notices.clear("estop")
    assert notices.lines == [] and ("removed", "E-STOP ENGAGED") in screen.log


def test_link_problem_offline_stale_and_good():
    state = {"t_s": 1.0}
    assert "OFFLINE" in link_problem(False, state, 0.0)
    assert "waiting" in link_problem(True, None, math.inf)
    assert link_problem(True, state, STALE_AFTER_S - 0.01) is None
    assert link_problem(True, state, 2.345) == "backend: NOT RESPONDING (no state for 2.3 s)"


def test_overlay_shows_the_link_banner_or_the_estop_frame():
    assert overlay_html(None, False) == ""
    estop = overlay_html(None, True)
    assert "E-STOP ENGAGED" in estop and "border:8px solid" in estop and "position:fixed" in estop
    lost = overlay_html("backend: <b>OFFLINE</b>", True)
    assert "&lt;b&gt;OFFLINE" in lost and "E-STOP" not in lost  # escaped; the link comes first


def _state(**over) -> dict:
    state = {
        "t_s": 5.0, "rtf": 1.0, "estop": False, "gait": "tripod", "operator_gait": "tripod", "adapting": False,
        "speed_mps": 0.1, "lease_holder": None, "stability": {"margin": 0.9, "margin_predicted": 0.88},
        "body": {"pos_m": [1.0, 0.0, 0.82], "rpy_rad": [0.0, 0.0, math.pi / 2], "vel_mps": [0.0, 0.1, 0.0],
                 "angvel_rad_s": [0.0, 0.0, 0.0]},
        "velocity_request": {"vx_mps": 0.15, "vy_mps": 0.0, "yaw_rate_rad_s": 0.0},
    }  # fmt: skip
    state.update(over)
    return state


def test_status_shows_auto_with_the_gait_it_chose_and_an_adaptation():
    assert gait_label(_state(operator_gait="auto", gait="tripod")) == "auto (tripod)"
    assert gait_label(_state(gait="quadruped", adapting=True)) == "quadruped (adapting; asked tripod)"


def test_status_motion_is_commanded_beside_measured_in_the_body_frame_and_says_stopping():
    walking = motion_line(_state())  # heading 90 deg, moving along world +y: forward in the body frame
    assert "commanded vx +0.15" in walking and "measured vx +0.10 vy +0.00" in walking
    assert "heading **90 deg**" in walking and "stopping" not in walking
    zero = {"vx_mps": 0.0, "vy_mps": 0.0, "yaw_rate_rad_s": 0.0}
    assert "**stopping**" in motion_line(_state(velocity_request=zero))
    assert "at rest" in motion_line(_state(velocity_request=zero, speed_mps=0.005))


def test_status_carries_the_2_s_minimum_margin_and_the_link():
    text = status_markdown(_state(), True, 0.0, 0.41)
    assert "lowest of the last 2 s **0.41**" in text and "backend: online" in text
    assert "NOT RESPONDING" in status_markdown(_state(), True, 3.0, None)


def test_history_min_margin_covers_the_last_2_s_only():
    history = StabilityHistory()
    legs = [{"force_n": [0.0, 0.0, 200.0], "phase": "stance"}] * 6
    for k in range(300):  # 6 s at 50 Hz, a dip to 0.3 at t = 2 s and to 0.6 at t = 5 s
        t = k * 0.02
        margin = 0.3 if abs(t - 2.0) < 0.01 else 0.6 if abs(t - 5.0) < 0.01 else 0.95
        history.append({"t_s": t, "legs": legs, "stability": {"margin": margin, "margin_predicted": margin}})
    assert history.min_margin(2.0) == pytest.approx(0.6)
    assert history.min_margin(10.0) == pytest.approx(0.3)
    assert StabilityHistory().min_margin(2.0) is None


def test_push_log_matches_the_sent_push_and_reads_others_from_the_message():
    log = PushLog()
    log.sent("alice via console", {"force_n": [0.0, 300.0, 0.0], "duration_s": 0.3, "point_body_m": [0, 0, 0.09]})
    push = log.accepted({"kind": "push", "operator": "alice via console", "t_s": 10.0, "message": "ignored"})
    assert push.point_body_m == (0.0, 0.0, 0.09) and push.end_s == pytest.approx(10.3)
    assert log.acting(10.1) is push and log.acting(10.4) is None and log.active is None
    arrow = push.arrow([1.0, 2.0, 0.8], [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)], None)
    np.testing.assert_allclose(arrow[0, 1], [1.0, 2.0, 0.89], atol=1e-9)  # tip at the point pushed
    np.testing.assert_allclose(arrow[0, 0], [1.0, 2.0 - 0.45, 0.89], atol=1e-9)  # 1.5 mm/N, along the force
    other = log.accepted({"kind": "push", "operator": "teleop", "t_s": 20.0,
                          "message": "push [-250.0, 0.0, 0.0] N for 0.5 s"})  # fmt: skip
    assert other.force_w_n == (-250.0, 0.0, 0.0) and other.point_body_m is None and other.end_s == 20.5
    assert log.accepted({"kind": "push", "t_s": 1.0, "message": "garbage"}) is None


def test_robot_tint_greys_for_a_bad_link_and_reddens_for_an_estop():
    rgb = (100, 100, 200)
    assert tinted(rgb, Tint.NORMAL) == rgb and tinted(rgb, Tint.GREY) == GREY_RGB
    red = tinted(rgb, Tint.ESTOP)
    assert red[0] > rgb[0] and red[2] < rgb[2] and red[0] <= ESTOP_RGB[0]
