"""COG motion (eqs 10-16): the body velocity solved for a COG velocity, checked by finite differences."""

import numpy as np
import pytest

from backend.control.cog_motion import body_velocity_for_cog, cog_of_stance
from robot_model.kinematics import body_ik
from robot_model.rotations import exp_so3

DT_S = 1e-5


def _stance(geom, rng):
    p0 = np.array([0.02, -0.01, geom.body.standing_height_m - 0.03]) + rng.normal(0.0, 0.01, 3)
    R0 = exp_so3(rng.normal(0.0, 0.03, 3))
    feet = geom.nominal_feet_in_body * [1, 1, 0] + [0.0, 0.0, geom.leg.foot_radius_m]
    return p0, R0, feet + rng.normal(0.0, 0.02, (6, 3)) * [1, 1, 0]


@pytest.mark.parametrize("swinging", [(), (0, 1), (2, 5)])
def test_cog_motion_body_velocity_gives_the_planned_cog_velocity(geom, rng, swinging):
    for _ in range(5):
        p0, R0, feet = _stance(geom, rng)
        feet_vel = np.zeros((6, 3))
        for leg in swinging:  # carried legs / swing feet move on their own trajectories
            feet_vel[leg] = rng.normal(0.0, 0.2, 3)
        w0 = rng.normal(0.0, 0.1, 3)
        cog_vel = rng.normal(0.0, 0.05, 3)
        pose = body_ik(geom, p0, R0, feet)
        v0 = body_velocity_for_cog(geom, p0, R0, pose, feet, feet_vel, cog_vel, w0)

        ahead, behind = (
            cog_of_stance(geom, p0 + v0 * h, exp_so3(w0 * h) @ R0, feet + feet_vel * h) for h in (DT_S, -DT_S)
        )
        numeric = (ahead - behind) / (2 * DT_S)
        assert np.allclose(numeric, cog_vel, atol=1e-7)


def test_cog_motion_moves_the_body_more_than_the_cog(geom, rng):
    """Support legs lag behind the body, so shifting the COG needs a larger body shift (legs are 46 %)."""
    p0, R0, feet = _stance(geom, rng)
    pose = body_ik(geom, p0, R0, feet)
    v0 = body_velocity_for_cog(geom, p0, R0, pose, feet, np.zeros((6, 3)), np.array([0.1, 0.0, 0.0]))
    assert 0.1 < v0[0] < 0.2 and abs(v0[1]) < 0.02
