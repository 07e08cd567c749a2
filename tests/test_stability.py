"""Stability observer: Kalman filter, ZMP (eqs 23, 24), margin (eq 25), pushes."""

import numpy as np
import pytest
from rig import Rig

from backend.control.controller import Command
from backend.control.gaits import Gait
from backend.control.stability import (
    ObserverConfig,
    StabilityObserver,
    convex_hull,
    edge_distances,
    margin,
    reference_margin_m,
    steady_state_gain,
    zmp_from_forces,
)
from backend.frames import PushRequest
from robot_model.kinematics import body_ik
from robot_model.mass import cog_world


def _point_line_distance(p, a, b):
    """Independent geometry: distance from p to the line through a and b."""
    (x0, y0), (x1, y1), (x2, y2) = p, a, b
    return abs((y2 - y1) * x0 - (x2 - x1) * y0 + x2 * y1 - y2 * x1) / np.hypot(y2 - y1, x2 - x1)


def test_stability_tripod_margin_matches_independent_geometry(geom, rng):
    feet = geom.nominal_feet_in_body[:, :2]
    for legs in ({0, 2, 4}, {1, 3, 5}):
        tri = feet[sorted(legs)]
        H = reference_margin_m(geom, frozenset(legs))
        for _ in range(50):
            w = rng.dirichlet([2, 2, 2])
            p = w @ tri  # a point inside the triangle
            expected = min(_point_line_distance(p, tri[i], tri[(i + 1) % 3]) for i in range(3)) / H
            assert margin(p, convex_hull(tri), H) == pytest.approx(min(expected, 1.0), abs=1e-12)
    # the tripod's H: the nominal COG to edge 1-3 (0.272 m from the body centre), a known case
    assert reference_margin_m(geom, frozenset({0, 2, 4})) == pytest.approx(
        _point_line_distance((0.0015, 0.0), feet[0], feet[2]), abs=2e-3
    )


def test_stability_margin_zero_outside_and_with_two_feet(geom):
    hull = convex_hull(geom.nominal_feet_in_body[:, :2])
    assert margin(np.array([2.0, 0.0]), hull, 0.5) == 0.0
    assert margin(np.zeros(2), hull[:2], 0.5) == 0.0
    assert margin(None, hull, 0.5) == 0.0
    assert edge_distances(np.array([2.0, 0.0]), hull).min() < 0.0


def test_stability_ideal_stance_scores_one(geom):
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    feet = p0 + geom.nominal_feet_in_body
    cog = cog_world(geom, p0, np.eye(3), body_ik(geom, p0, np.eye(3), feet))[:2]
    for legs in ({0, 1, 2, 3, 4, 5}, {0, 2, 4}, {1, 3, 5}, {0, 1, 3, 4}, {1, 2, 4, 5}):
        hull = convex_hull(feet[sorted(legs), :2])
        assert margin(cog, hull, reference_margin_m(geom, frozenset(legs))) == pytest.approx(1.0, abs=1e-9)


def test_stability_zmp_from_forces_is_centre_of_pressure():
    feet = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    np.testing.assert_allclose(zmp_from_forces(feet, np.array([1.0, 1.0, 2.0])), [0.25, 1.0])
    assert zmp_from_forces(feet, np.zeros(3)) is None


def test_stability_kalman_gain_is_steady_state_of_filterpy_iteration():
    gain, prior = steady_state_gain(0.002, 8.0, 1e10)
    # the steady state satisfies K = P H^T (H P H^T + R)^-1 for the predicted covariance
    np.testing.assert_allclose(gain[:, 0], prior[:, 0] / (prior[0, 0] + 64.0), rtol=1e-9)
    assert 0.0 < gain[0, 0] < 1.0


def test_stability_prediction_follows_a_force_ramp_ahead_of_the_measurement(geom):
    """On a noiseless ramp the constant-rate model predicts exactly: the filter has no lag once settled."""
    observer = StabilityObserver(geom, ObserverConfig(horizon_s=0.02))
    feet = geom.nominal_feet_in_body
    rate = 500.0  # N/s
    for k in range(3000):
        estimate = observer.update(np.full(6, 200.0 + rate * k * 0.002), feet)
    last = 200.0 + rate * 2999 * 0.002
    np.testing.assert_allclose(estimate.force_filtered_n, last, atol=1e-6)
    np.testing.assert_allclose(estimate.force_next_n, last + rate * 0.002, atol=1e-6)
    np.testing.assert_allclose(estimate.force_predicted_n, last + rate * 0.02, atol=1e-6)


def test_stability_contact_hysteresis(geom):
    observer = StabilityObserver(geom, ObserverConfig(force_noise_n=1.0, force_accel_psd=1e12))
    feet = geom.nominal_feet_in_body
    states = []
    for force in [200.0] * 50 + [30.0] * 50 + [10.0] * 50 + [30.0] * 50 + [60.0] * 50:
        states.append(observer.update(np.full(6, force), feet).contact[0])
    assert states[49] and states[99]  # 30 N: still on (above the 15 N release)
    assert not states[149] and not states[199]  # released at 10 N, 30 N does not re-engage
    assert states[249]  # 60 N is above the 40 N engage threshold


def test_stability_config_rejects_inverted_hysteresis():
    with pytest.raises(ValueError, match="hysteresis"):
        ObserverConfig(contact_on_n=20.0, contact_off_n=30.0)


def test_stability_standing_zmp_is_cog_projection_and_margin_one(geom):
    rig = Rig(geom)
    telemetry = rig.run(Command(), 1.0)
    zmp = np.mean([t.stability.zmp_w_m for t in telemetry[-250:]], axis=0)
    np.testing.assert_allclose(zmp, rig.sim.cog_w()[:2], atol=0.005)
    assert np.mean([t.stability.margin for t in telemetry[-250:]]) == pytest.approx(1.0, abs=0.02)


def _lowpass(x, n=25):
    kernel = np.ones(n) / n
    return np.column_stack([np.convolve(x[:, i], kernel, mode="valid") for i in range(x.shape[1])])


def test_stability_eq23_and_eq24_zmps_agree_while_walking(geom):
    rig = Rig(geom)
    telemetry = rig.run(Command(0.15, gait=Gait.TRIPOD), 8.0)[500:]
    forces = np.array([t.stability.zmp_w_m for t in telemetry[:-1]])
    multibody = np.array([t.zmp_multibody_w_m for t in telemetry[1:]])  # eq 23 is one tick old
    error = np.linalg.norm(_lowpass(forces) - _lowpass(multibody), axis=1)  # 50 ms moving averages
    assert np.percentile(error, 99) < 0.02


@pytest.mark.parametrize(
    ("push", "reason"),
    [
        (PushRequest((float("nan"), 0.0, 0.0), 0.3), "3 finite numbers"),
        (PushRequest((float("inf"), 0.0, 0.0), 0.3), "3 finite numbers"),
        (PushRequest((0.0, 6000.0, 0.0), 0.3), "exceeds the 5000 N limit"),
        (PushRequest((0.0, 100.0, 0.0), 0.0), "push duration"),
        (PushRequest((0.0, 100.0, 0.0), 0.3, (5.0, 0.0, 0.0)), "on the body"),
        (PushRequest("left", 0.3), "3 finite numbers"),
    ],
)
def test_stability_bad_push_is_refused_and_the_loop_goes_on(geom, push, reason):
    rig = Rig(geom)
    rig.run(Command(0.1), 0.3)
    telemetry = rig.run(Command(0.1, push=push), 0.3, then=Command(0.1))
    refusals = [e.message for t in telemetry for e in t.events if e.kind == "refused"]
    assert len(refusals) == 1 and reason in refusals[0]
    assert not rig.sim.push_active
    assert telemetry[-1].command.vx_mps == pytest.approx(0.1)


def test_stability_push_through_controller_moves_the_zmp(geom):
    rig = Rig(geom)
    rig.run(Command(), 0.5)
    push = PushRequest((0.0, 300.0, 0.0), 0.3, (0.0, 0.0, 0.09))
    telemetry = rig.run(Command(push=push), 0.3, then=Command())
    shift = max(t.stability.zmp_w_m[1] for t in telemetry)
    # quasi-static ZMP shift F h / (m g), h the push height above the ground; a sudden (step) load on
    # the compliant robot overshoots it, but a second-order step response never exceeds twice its final value
    static = 300.0 * (geom.body.standing_height_m + 0.09) / geom.weight_n
    assert 0.9 * static <= shift <= 2.0 * static


def test_stability_kalman_prediction_beats_previous_sample_on_walking_log(geom):
    """On a recorded walking log, the one-tick Kalman prediction is closer to the next measured force
    than the last measured force is: the prediction is worth having."""
    from backend.control.adaptation import AdaptationConfig

    rig = Rig(geom, adaptation_config=AdaptationConfig(enabled=False))
    telemetry = rig.run(Command(0.15, gait=Gait.TRIPOD), 8.0)
    log = [t.foot_force_z_n for t in telemetry]
    forces = np.array(log)[500:]  # a recorded log, replayed through a fresh observer
    observer = StabilityObserver(geom)
    predicted = np.array([observer.update(f, geom.nominal_feet_in_body).force_next_n for f in forces])
    kalman_rms = np.sqrt(np.mean((predicted[:-1] - forces[1:]) ** 2))
    hold_rms = np.sqrt(np.mean((forces[:-1] - forces[1:]) ** 2))
    assert kalman_rms < hold_rms, (kalman_rms, hold_rms)


def test_stability_planned_margin_follows_the_observed_one_and_a_push_falls_below_it(geom):
    """The margin of the planned COG over the planned support (what the adapter compares with) is the
    observed margin while the robot walks: half the time within 0.03 of it (the tripod's swinging legs
    shake the rest by up to 0.2 of H, measured); a sideways push takes the observed one well below it."""
    from backend.control.adaptation import AdaptationConfig

    slack = AdaptationConfig().planned_slack
    rig = Rig(geom, adaptation_config=AdaptationConfig(enabled=False))

    def gaps(command, seconds, then=None):
        out = []
        for _ in range(round(seconds / rig.controller.control_dt_s)):
            frame = rig.frame
            actuators, tel = rig.controller.step(frame, command)
            command = then or command
            out.append(tel.stability.margin_predicted - rig.controller.planned_margin(frame, tel.stability))
            rig.frame = rig.sim.step(actuators)
        return np.array(out)

    walking = gaps(Command(0.15, gait=Gait.TRIPOD), 6.0)[500:]
    assert np.median(np.abs(walking)) < 0.03, np.median(np.abs(walking))
    gaps(Command(), 2.0)
    push = PushRequest((0.0, 300.0, 0.0), 0.3, (0.0, 0.0, 0.09))
    pushed = gaps(Command(push=push), 0.6, then=Command())
    assert pushed.min() < -2 * slack, pushed.min()


def test_stability_planned_margin_counts_a_stance_foot_the_observer_does_not_feel(geom):
    """The planned margin is over the feet the plan stands on, not over those in contact: a stance foot that
    hangs clear of the ground is a surprise to act on, not part of the plan. (Over the contact polygon, two
    rear feet clear of the bricks took the planned margin to 0 with the observed one; the adapter let a front
    foot lift over the three left, and bricks.laz started 2 cm to the side fell.)"""
    from dataclasses import replace

    from backend.control.stability import convex_hull, margin

    rig = Rig(geom)
    for _ in range(round(1.0 / rig.controller.control_dt_s)):
        actuators, tel = rig.controller.step(rig.frame, Command())
        rig.frame = rig.sim.step(actuators)
    estimate = tel.stability
    standing = rig.controller.planned_margin(rig.frame, estimate)
    assert standing == pytest.approx(estimate.margin, abs=0.05)  # six feet down, as planned
    feet = np.asarray(estimate.support_polygon_w_m)
    assert len(feet) == 6
    front = replace(estimate, support_polygon_w_m=convex_hull(feet[np.argsort(feet[:, 0])[-4:]]))
    assert margin(rig.frame.body_pos_w_m[:2], front.support_polygon_w_m, estimate.reference_margin_m) < 0.5 * standing
    assert rig.controller.planned_margin(rig.frame, front) == standing
