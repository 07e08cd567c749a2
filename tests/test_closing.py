"""Closing the stance when stopped (backend.control.closing), without physics: eq (25) of the body at rest over
the feet a closing step leaves down, and one foot at a time where a swing set would leave a narrow support."""

import numpy as np
import pytest

from backend.control import closing
from backend.control.gaits import PHASE_TABLES, Gait
from backend.control.planner import GaitPlanner
from backend.control.stability import reference_margin_m
from robot_model.kernels import cog_world_of_feet

TRIPOD_A = PHASE_TABLES[Gait.TRIPOD].steps[0]


@pytest.fixture
def planner(geom):
    p = GaitPlanner(geom)
    feet = geom.nominal_feet_in_body * [1, 1, 0] + [0, 0, geom.leg.foot_radius_m]
    p.reset(0.0, np.array([0.0, 0.0, geom.body.standing_height_m]), 0.0, feet)
    return p


def _body(geom, x: float = 0.0, y: float = 0.0) -> np.ndarray:
    return np.array([x, y, geom.body.standing_height_m, 0.0])


def _point_line_margin(point, a, b, c, reference_m):
    """Eq (25) by hand: the least distance of ``point`` to the triangle's three sides (inside), over H."""
    distances = []
    for p, q in ((a, b), (b, c), (c, a)):
        edge, rel = q - p, point - p
        distances.append(abs(edge[0] * rel[1] - edge[1] * rel[0]) / np.hypot(*edge))
    return min(min(distances) / reference_m, 1.0)


def test_closing_the_nominal_stance_scores_one_and_a_shifted_body_its_edge_distance(planner, geom) -> None:
    assert closing.support_margin(planner, _body(geom), TRIPOD_A) == pytest.approx(1.0)
    body = _body(geom, 0.12, 0.03)  # toward an edge of the other tripod, still inside
    support = sorted(set(range(6)) - TRIPOD_A)
    feet = planner._feet_w[support, :2]
    cog = cog_world_of_feet(geom, body[:3], np.eye(3), planner._feet_w)[:2]
    expected = _point_line_margin(cog, *feet, reference_margin_m(geom, frozenset(support)))
    assert 0.0 < expected < 0.9
    assert closing.support_margin(planner, body, TRIPOD_A) == pytest.approx(expected, abs=1e-9)


def test_closing_lifts_the_swing_set_over_a_wide_support_and_one_foot_over_a_narrow_one(planner, geom) -> None:
    planner._feet_w[:, 0] -= 0.08  # every foot 8 cm behind its place (a halt mid-stride): all open
    assert closing.off_nominal(planner, np.zeros(2), 0.0) == frozenset(range(6))
    centred = _body(geom, -0.08)  # the body over its feet: the tripod keeps a wide margin
    assert closing.support_margin(planner, centred, TRIPOD_A) >= closing.SAFE_CLOSING_MARGIN
    assert closing.closing_legs(planner, centred, TRIPOD_A) == TRIPOD_A
    ahead = _body(geom, 0.04)  # 12 cm ahead of its feet: lifting the tripod would leave a narrow support
    assert closing.support_margin(planner, ahead, TRIPOD_A) < closing.SAFE_CLOSING_MARGIN
    (leg,) = closing.closing_legs(planner, ahead, TRIPOD_A)
    margins = {k: closing.support_margin(planner, ahead, frozenset({k})) for k in range(6)}
    assert margins[leg] == max(margins.values())
    planner._closed |= {leg}  # closed feet are not lifted again
    assert leg not in closing.closing_legs(planner, ahead, TRIPOD_A)
    planner._closed |= set(range(6))  # all closed: the gait's set (the planner settles before asking)
    assert closing.closing_legs(planner, ahead, TRIPOD_A) == TRIPOD_A


def test_closing_garbage_body_is_refused_or_scored_not_crashing(planner, geom) -> None:
    """A body far off its feet (legs out of reach) is scored with the body's own point for the COG."""
    far = _body(geom, 5.0)
    assert closing.support_margin(planner, far, TRIPOD_A) == 0.0
    assert closing.support_margin(planner, _body(geom), frozenset(range(4))) == 0.0  # two feet left: none
