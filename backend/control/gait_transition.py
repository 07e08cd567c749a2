"""Gait transitions: the order of a new gait's first steps, and the step a new gait starts with."""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

import numpy as np

from backend.control.feasibility import yaw_rotation
from backend.control.gaits import PHASE_TABLES, Gait, GaitParams
from backend.control.stability import convex_hull, edge_distances
from backend.control.step import TRANSITION_MARGIN_M, BodyVelocity
from robot_model.geometry import N_LEGS
from robot_model.rotations import Array

if TYPE_CHECKING:
    from backend.control.planner import GaitPlanner


def transition_order(
    p: GaitPlanner, gait: Gait, params: GaitParams, body_xy: Array, command: BodyVelocity, yaw: float
) -> list[int]:
    """The order of the new gait's first steps after a gait change (each once), chosen for the widest
    worst-case margin: the body's ground projection to the edges of the support polygon, at the
    start and end of every step (the edge distance is concave along a straight path, so the ends
    bound it), the feet standing where the old gait left them until they step, then landing where
    :meth:`GaitPlanner._make_step` puts them. Orders tried: every permutation for up to three steps, else the
    table's rotations. Ties go to the table's order from the step whose legs swung longest ago."""
    table = PHASE_TABLES[gait]
    n, T = table.n_steps, params.step_period_s
    v = yaw_rotation(yaw)[:2, :2] @ np.array([command.vx_mps, command.vy_mps])
    stance_s = table.stance_steps * T
    rot = yaw_rotation(yaw)[:2, :2]
    if n <= 3:
        orders = [list(p) for p in itertools.permutations(range(n))]
    else:
        orders = [[(k + j) % n for j in range(n)] for k in range(n)]
    stale = choose_table_index(p, gait, 0)
    best, best_key = orders[0], (-math.inf, -math.inf)
    for order in orders:
        feet = p._feet_w[:, :2].copy()
        xy, worst = np.asarray(body_xy, dtype=float), math.inf
        for k in order:
            legs = table.steps[k]
            support = [leg for leg in range(N_LEGS) if leg not in legs]
            hull = convex_hull(feet[support])
            end = xy + v * T
            worst = min(worst, *(float(edge_distances(q, hull).min()) for q in (xy, end)))
            for leg in legs:
                feet[leg] = end + v * 0.5 * stance_s + rot @ p._nominal_xy[leg]
            xy = end
        key = (min(worst, TRANSITION_MARGIN_M), 1.0 if order[0] == stale else 0.0)
        if key > best_key:
            best, best_key = order, key
    return best


def choose_table_index(p: GaitPlanner, gait: Gait, index: int) -> int:
    """Start a new gait with the step whose legs swung longest ago."""
    steps = PHASE_TABLES[gait].steps
    scores = [min(index - p._last_swing[leg] for leg in legs) for legs in steps]
    return int(np.argmax(scores))
