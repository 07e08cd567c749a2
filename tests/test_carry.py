"""Carrying gaits (paper 4.1.2): tables with held legs, the payload mass model and its COG Jacobian, the
COG-shift body velocity, refusals, and real MuJoCo runs carrying a welded payload."""

import functools
import math

import numpy as np
import pytest

from backend.control.carry import (
    CarryConfig,
    Payload,
    carry_refusal,
    closest_point_in,
    cog_jacobian_with_payload,
    cog_with_payload,
    payload_for,
    shrunk_polygon,
)
from backend.control.cog_motion import body_velocity_for_cog
from backend.control.controller import Command, Controller
from backend.control.gaits import PHASE_TABLES, Gait, PhaseTable, carry_one_table
from backend.control.stability import convex_hull, edge_distances, inradius_m, reference_margin_m
from backend.control.trajectory import Quintic
from backend.scenarios.carry import CarrySpec, run_carry
from backend.wire.protocol import GaitCmd, parse_command
from backend.world.sim import SimRobot
from robot_model.kinematics import body_fk, body_ik, nominal_feet_in_leg_frames
from robot_model.rotations import exp_so3

DT = 1e-6


def _stance(geom, rng, lifted=(0,)):
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m]) + rng.normal(0.0, 0.01, 3)
    R0 = exp_so3(rng.normal(0.0, 0.02, 3))
    feet = p0 * [1, 1, 0] + geom.nominal_feet_in_body * [1, 1, 0] + [0.0, 0.0, geom.leg.foot_radius_m]
    feet = feet + rng.normal(0.0, 0.02, (6, 3)) * [1, 1, 0]
    for leg in lifted:
        feet[leg, 2] += 0.1
    return p0, R0, feet


def test_carry_tables_hold_legs_and_walk_the_others_once():
    one, two = PHASE_TABLES[Gait.CARRY_ONE], PHASE_TABLES[Gait.CARRY_TWO]
    assert one.held == {0} and one.walking_legs == {1, 2, 3, 4, 5} and one.n_steps == 5
    assert two.held == {0, 1} and two.walking_legs == {2, 3, 4, 5} and two.n_steps == 4
    assert all(len(step) == 1 for step in one.steps + two.steps)
    assert one.duty_factor == pytest.approx(4 / 5) and two.duty_factor == pytest.approx(3 / 4)
    assert carry_one_table(3).held == {3} and 3 not in {leg for s in carry_one_table(3).steps for leg in s}
    with pytest.raises(ValueError, match="exactly once"):  # a held leg never swings
        PhaseTable("bad", tuple(frozenset({leg}) for leg in range(6)), frozenset({0}))
    with pytest.raises(ValueError, match="three supporting"):
        PhaseTable("bad", (frozenset({2, 3}), frozenset({4, 5})), frozenset({0, 1}))
    assert Gait.parse("Carry-Two") is Gait.CARRY_TWO


@pytest.mark.parametrize("bad", [6, -1, True, 1.5])
def test_carry_config_rejects_bad_held_leg(bad):
    with pytest.raises(ValueError, match="held leg"):
        CarryConfig(held_leg=bad)


@pytest.mark.parametrize("mass", [math.nan, -1.0, math.inf])
def test_carry_config_and_payload_reject_bad_masses(mass):
    with pytest.raises(ValueError, match="payload_one_kg"):
        CarryConfig(payload_one_kg=mass)
    with pytest.raises(ValueError, match="payload mass"):
        Payload(mass, (0,), (0.0, 0.0, 0.0), (0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="payload legs"):
        Payload(5.0, (7,), (0.0, 0.0, 0.0), (0.1, 0.1, 0.1))


def _cog_moved(geom, payload, p0, R0, q, v, w, qd, h):
    """COG with the body moved by (v, w) h and the actuators by qd h (feet from the leg FK)."""
    p, R = p0 + v * h, exp_so3(w * h) @ R0
    return cog_with_payload(geom, p, R, body_fk(geom, p, R, q + qd * h, nominal_feet_in_leg_frames(geom)), payload)


def _cog_rigid(geom, payload, p, R0, feet, in_body):
    """COG with the body at p, support feet where they are, held feet at ``in_body`` (body frame)."""
    moved = feet.copy()
    for leg, r in in_body.items():
        moved[leg] = p + R0 @ r
    return cog_with_payload(geom, p, R0, moved, payload)


@pytest.mark.parametrize("gait", [Gait.CARRY_ONE, Gait.CARRY_TWO], ids=lambda g: g.value)
def test_carry_cog_jacobian_with_payload_matches_finite_differences(geom, rng, gait):
    payload = payload_for(gait, CarryConfig())
    for _ in range(3):
        p0, R0, feet = _stance(geom, rng, payload.legs)
        q = body_ik(geom, p0, R0, feet).q_m
        jac = cog_jacobian_with_payload(geom, p0, R0, feet, payload)
        v, w, qd = rng.normal(0.0, 0.1, 3), rng.normal(0.0, 0.1, 3), rng.normal(0.0, 0.05, (6, 3))

        numeric = (
            _cog_moved(geom, payload, p0, R0, q, v, w, qd, DT) - _cog_moved(geom, payload, p0, R0, q, v, w, qd, -DT)
        ) / (2 * DT)
        assert np.allclose(jac @ np.concatenate([v, w, qd.ravel()]), numeric, atol=1e-6)
        # the payload moves the COG toward its grip: a real mass in the model
        bare = cog_with_payload(geom, p0, R0, feet, None)
        grip = payload.grip_w(R0, feet)
        total = geom.total_mass_kg + payload.mass_kg
        assert np.allclose(
            cog_with_payload(geom, p0, R0, feet, payload), bare + payload.mass_kg * (grip - bare) / total
        )


def test_carry_body_velocity_with_rigid_held_legs_and_payload_gives_the_cog_velocity(geom, rng):
    """Eqs 10-16 with legs 1, 2 holding the 15 kg box rigid with the body, support feet fixed."""
    payload = payload_for(Gait.CARRY_TWO, CarryConfig())
    held = frozenset(payload.legs)
    for _ in range(3):
        p0, R0, feet = _stance(geom, rng, payload.legs)
        in_body = {leg: R0.T @ (feet[leg] - p0) for leg in held}
        wanted = rng.normal(0.0, 0.05, 3)
        pose = body_ik(geom, p0, R0, feet)
        v0 = body_velocity_for_cog(
            geom,
            p0,
            R0,
            pose,
            feet,
            np.zeros((6, 3)),
            wanted,
            rigid_legs=held,
            payload_kg=payload.mass_kg,
            grip_legs=payload.legs,
            grip_offset_w_m=R0 @ np.array(payload.offset_body_m),
        )

        ahead, behind = (_cog_rigid(geom, payload, p0 + v0 * h, R0, feet, in_body) for h in (DT, -DT))
        assert np.allclose((ahead - behind) / (2 * DT), wanted, atol=1e-6)


def test_carry_polygon_shrink_and_closest_point():
    square = convex_hull(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
    inner = shrunk_polygon(square, 0.1)
    assert np.allclose(sorted(map(tuple, inner.round(9))), [(0.1, 0.1), (0.1, 0.9), (0.9, 0.1), (0.9, 0.9)])
    assert np.allclose(closest_point_in(inner, [2.0, 0.5]), [0.9, 0.5])
    assert np.allclose(closest_point_in(inner, [0.5, 0.5]), [0.5, 0.5])
    assert shrunk_polygon(square, 0.6) is None


def test_stability_reference_margin_for_carrying_supports(geom):
    """Legs 3..6 (1, 2 held) and their triangles do not surround the nominal COG: H is the inradius."""
    nominal = geom.nominal_feet_in_body[:, :2]
    for legs in ({2, 3, 4, 5}, {3, 4, 5}, {2, 4, 5}, {2, 3, 5}, {2, 3, 4}):
        hull = convex_hull(nominal[sorted(legs)])
        assert edge_distances(np.zeros(2), hull).min() < 0.01  # the nominal COG is on an edge or outside
        assert reference_margin_m(geom, frozenset(legs)) == pytest.approx(inradius_m(hull))
        assert inradius_m(hull) > 0.15
    assert reference_margin_m(geom, frozenset({0, 2, 4})) == pytest.approx(0.2707, abs=1e-3)  # tripods unchanged
    assert reference_margin_m(geom, frozenset(range(6))) == pytest.approx(0.5165, abs=1e-3)


def _refusal(geom, **changes):
    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    feet = p0 * [1, 1, 0] + geom.nominal_feet_in_body * [1, 1, 0] + [0.0, 0.0, geom.leg.foot_radius_m]
    kwargs = dict(
        current_gait=Gait.TRIPOD,
        body_pos_w_m=p0,
        body_yaw_rad=0.0,
        body_speed_mps=0.0,
        swinging=False,
        body_rpy_rad=np.zeros(3),
        feet_w_m=feet,
        margin=0.95,
        config=CarryConfig(),
    )
    gait = changes.pop("gait", Gait.CARRY_TWO)
    kwargs.update(changes)
    return carry_refusal(geom, gait, **kwargs)


def test_carry_refusal_names_the_reason(geom):
    assert _refusal(geom) is None and _refusal(geom, gait=Gait.CARRY_ONE) is None
    assert _refusal(geom, gait=Gait.TRIPOD) is None  # not a carrying gait: nothing to check
    assert "moving" in _refusal(geom, body_speed_mps=0.15)
    assert "a foot swings" in _refusal(geom, swinging=True)
    assert "tilted 8.0 deg" in _refusal(geom, body_rpy_rad=np.array([0.0, math.radians(8.0), 0.0]))
    p0 = np.array([0.0, 0.0, 0.82])
    feet = geom.nominal_feet_in_body + p0
    feet[[0, 1, 2, 5], 2] += 0.15  # feet on two levels, as mid-stairs
    stairs = _refusal(geom, feet_w_m=feet)
    assert "not level" in stairs
    assert "leave the stairs first" in _refusal(geom, on_stairs=True, body_speed_mps=0.1)
    assert "margin 0.10 is below 0.30" in _refusal(geom, margin=0.1)
    assert "unknown" in _refusal(geom, margin=None)
    assert "put the load down first" in _refusal(geom, current_gait=Gait.CARRY_ONE)
    back = p0 * [1, 1, 0] + geom.nominal_feet_in_body * [1, 1, 0] + [0.0, 0.0, geom.leg.foot_radius_m]
    back[[2, 5], 0] -= 0.3  # middle feet far back: the COG would have to go ~0.47 m back
    heavy = CarryConfig(payload_two_kg=30.0)
    assert _refusal(geom, feet_w_m=back, config=heavy) is None  # long legs: the body can go 0.6 m back
    far = _refusal(geom, feet_w_m=back, config=heavy, stroke_margin_m=0.05)  # ... not with 5 cm of stroke to spare
    assert "legs 1, 2 needs a 0.4" in far and "cannot reach" in far
    back[[3, 4], 0] = back[2, 0] - 0.1  # rear feet up to the middle ones: no room for the margin
    assert "enclose no point 0.08 m inside" in _refusal(geom, feet_w_m=back)


@functools.cache
def _carry_run(gait: Gait, distance_m: float) -> dict:
    from robot_model import REFERENCE

    return run_carry(REFERENCE, CarrySpec(gait=gait, distance_m=distance_m, max_duration_s=60.0))


def test_carry_one_walks_with_the_payload_held():
    """Shortened to 0.5 m for the test's wall time; ``hexapod scenario carry-one`` walks 2 m (README)."""
    s = _carry_run(Gait.CARRY_ONE, 0.5)
    assert not s["fell"] and s["reached_distance"] and s["distance_m"] >= 0.5
    assert not s["payload_dropped"] and s["max_grip_error_m"] < 0.01
    assert s["min_margin_at_lift"] > 0.1 and s["min_cog_edge_at_lift_m"] > 0.03
    assert s["min_margin"] > 0.05  # from the take-up to the put-down, every tick
    assert s["put_down"] and s["lifts"] >= 10


def test_carry_two_shifts_the_cog_before_each_lift():
    """Shortened to 0.4 m for the test's wall time; ``hexapod scenario carry-two`` walks 1 m (README).

    At every lift of legs 3..6 the margin is above zero and the true COM (robot and box) lies inside the
    remaining triangle; the observer's margin stays above zero from the take-up to the put-down (walking
    legs unload slowly before they swing, long shifts accelerate gently, held feet that still stand count).
    The COG, closed loop on the encoders (backend.control.cog_tracking), follows its plan relative to the
    true support feet within 1 cm."""
    s = _carry_run(Gait.CARRY_TWO, 0.4)
    assert not s["fell"] and s["reached_distance"]
    assert not s["payload_dropped"]
    assert s["min_margin_at_lift"] > 0.1 and s["min_cog_edge_at_lift_m"] > 0.03
    assert s["min_margin"] > 0.0 and s["min_margin_during_swings"] > 0.05
    assert s["cog_tracking_error_m"] < 0.01 and s["cog_shift_tracking_error_m"] < 0.02
    assert s["lifts"] >= 8 and s["put_down"]


@pytest.mark.parametrize("distance", [0.0, 0.05, 0.27])
def test_carry_long_shift_stretches_to_the_acceleration_limit(distance):
    """A COG shift's quintic peaks at 5.77 d / T^2: a long shift takes the time that keeps it at the limit,
    a short one the gait's period."""
    cfg = CarryConfig()
    period = cfg.shift_period_s(Gait.CARRY_TWO, distance)
    assert period >= cfg.shift_period_two_s
    quintic = Quintic.rest_to_rest(np.zeros(1), np.array([distance]), period)
    peak = max(abs(float(quintic(t)[2][0])) for t in np.linspace(0.0, period, 2001))
    assert peak <= cfg.shift_max_accel_mps2 * (1 + 1e-6)
    if period > cfg.shift_period_two_s:
        assert peak == pytest.approx(cfg.shift_max_accel_mps2, rel=1e-4)


def test_carry_controller_refuses_while_walking_and_before_the_margin_is_known(geom):
    sim = SimRobot(geom)
    controller = Controller(geom, control_dt_s=sim.config.control_dt_s)
    frame = sim.read()
    controller.reset(frame)
    messages = []
    for k in range(1000):  # 2 s: refused at once (no margin yet), then while walking
        command = Command(gait=Gait.CARRY_TWO) if k < 100 else Command(0.15, gait=Gait.TRIPOD)
        if k >= 900:
            command = Command(0.15, gait=Gait.CARRY_ONE)
        actuators, tel = controller.step(frame, command)
        frame = sim.step(actuators)
        messages += [e.message for e in tel.events if e.kind == "refused"]
    assert any("carry-two refused: stability margin unknown" in m for m in messages), messages
    assert any("carry-one refused: robot is moving" in m for m in messages), messages
    assert tel.gait is Gait.TRIPOD and controller.plan.gait is Gait.TRIPOD


def test_carry_protocol_gait_names():
    for gait in (Gait.CARRY_ONE, Gait.CARRY_TWO):
        cmd = parse_command("gait", f'{{"gait": "{gait.value}", "operator": "ana"}}')
        assert isinstance(cmd, GaitCmd) and cmd.requested is gait


@pytest.mark.parametrize("args", [["--distance", "-1"], ["--vx", "nan"], ["--max-duration", "0"]])
def test_carry_cli_rejects_bad_arguments(args, capsys):
    from backend.cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(["scenario", "carry-two", *args])
    assert exc.value.code == 2
    assert "error: argument" in capsys.readouterr().err
