"""The operator's stop in real MuJoCo (``Controller.halt``): at any phase of the tripod the body is at rest within
0.6 s and coasts less than 8 cm (issue 27), with no adaptation set off by the stop itself."""

import numpy as np
import pytest

from backend.control.compliance import ComplianceConfig
from backend.control.controller import Command, Controller
from backend.control.gaits import Gait
from backend.control.posture import PostureConfig
from backend.world.sim import SimRobot

SPEED_MPS = 0.16
AT_REST_MPS = 0.02
WATCH_S = 1.5


def _halt_after(geom, walk_s: float, compliance: bool) -> tuple[float, float, list[tuple[str, str]]]:
    """Walk the tripod at SPEED_MPS for ``walk_s``, halt, watch WATCH_S: (the last time the body's horizontal
    speed was at or above AT_REST_MPS, the distance it coasted, the events after the halt)."""
    options = {"compliance_config": ComplianceConfig(), "posture_config": PostureConfig()} if compliance else {}
    sim = SimRobot(geom)
    controller = Controller(geom, control_dt_s=sim.config.control_dt_s, **options)
    frame = sim.read()
    controller.reset(frame)
    walk = Command(SPEED_MPS, gait=Gait.TRIPOD)
    for _ in range(round(walk_s / controller.control_dt_s)):
        actuators, _ = controller.step(frame, walk)
        frame = sim.step(actuators)
    assert np.hypot(*frame.body_vel_w_mps[:2]) > 0.1
    released_xy, released_s = frame.body_pos_w_m[:2].copy(), frame.time_s
    controller.halt("test stop")
    moving_s, events = 0.0, []
    for _ in range(round(WATCH_S / controller.control_dt_s)):
        actuators, tel = controller.step(frame, Command(gait=Gait.TRIPOD))
        frame = sim.step(actuators)
        events += [(e.kind, e.message) for e in tel.events]
        if np.hypot(*frame.body_vel_w_mps[:2]) >= AT_REST_MPS:
            moving_s = frame.time_s - released_s
    controller.close()
    return moving_s, float(np.linalg.norm(frame.body_pos_w_m[:2] - released_xy)), events


# Halt instants across one tripod step (1.7 s): 3.1 s left a narrow support for the closing tripod (the adapter
# then stepped into a push that never came: 0.61 s); at 3.5 s every swing foot had touched down early and the
# body walked on to the next step, which slowed it over a whole period (1.42 s, 0.16 m).
@pytest.mark.parametrize("walk_s", [3.1, 3.3, 3.5, 3.8])
def test_halt_with_compliance_rests_within_0_6_s_at_any_phase(geom, walk_s) -> None:
    moving_s, coast_m, events = _halt_after(geom, walk_s, compliance=True)
    print(f"halt after {walk_s} s: at rest after {moving_s:.3f} s, coast {coast_m * 100:.1f} cm")
    assert moving_s < 0.6 and coast_m < 0.08, events
    assert not [e for e in events if e[0] == "adapt"], events
    assert any(kind == "touchdown" and "test stop" in message for kind, message in events), events


def test_halt_with_every_foot_down_brings_the_body_to_rest_without_a_step(geom) -> None:
    _, coast_m, events = _halt_after(geom, 3.5, compliance=True)
    assert ("touchdown", "all feet down, the body brought to rest: test stop") in events
    assert coast_m < 0.04


def test_halt_without_compliance_closes_one_foot_at_a_time_over_a_narrow_support(geom) -> None:
    """Blind (no touch-down sensing): halted at 3.8 s, the closing tripod would have stood on a margin the
    adapter took for a push (1.47 s, 6 cm); the closing steps lift one foot at a time instead."""
    moving_s, coast_m, events = _halt_after(geom, 3.8, compliance=False)
    assert moving_s < 0.6 and coast_m < 0.08, events
    assert not [e for e in events if e[0] == "adapt"], events
