"""Push recovery, paper section 5.2, without adaptation (as in the paper's experiment)."""

import functools
import json
import tempfile
from pathlib import Path

import pytest

from backend.scenarios.push import PushSpec, run_pushes

RECORDING = Path(tempfile.mkdtemp(prefix="push-")) / "pr.mcap"  # the run, as --record writes it


@functools.cache
def _recovery():
    from backend.recording.writer import Recorder
    from robot_model import REFERENCE

    with Recorder(RECORDING, robot_id="hexapod", source="scenario push-recovery", block=True) as recorder:
        summary, _ = run_pushes(REFERENCE, PushSpec(adapt=False), recorder)
    return summary


def test_push_recovery_margins_fall_with_each_push():
    pushes = _recovery()["pushes"]
    assert len(pushes) == 3
    minima = [p["min_margin"] for p in pushes]
    assert minima[0] > minima[1] > minima[2]
    assert minima[2] == 0.0


def test_push_recovery_third_push_lifts_foot_3_and_robot_recovers():
    s = _recovery()
    first, second, third = s["pushes"]
    assert first["min_feet_in_contact"] == second["min_feet_in_contact"] == 3  # foot 3 holds on
    assert third["min_feet_in_contact"] <= 2
    assert third["foot3_min_force_n"] < 15.0
    assert not s["fell"] and s["recovered"]
    for push in s["pushes"]:
        assert push["recovery_time_s"] is not None and push["recovery_time_s"] < 2.0


def test_push_recovery_prediction_leads_the_measured_minimum():
    for push in _recovery()["pushes"][1:]:
        assert push["lead_time_s"] is not None and push["lead_time_s"] > 0.0


def test_push_spec_rejects_garbage():
    with pytest.raises(ValueError, match="one force per push time"):
        PushSpec(forces_n=(100.0,), times_s=(1.0, 2.0))
    with pytest.raises(ValueError, match=r"\[0, 5000\] N"):
        PushSpec(forces_n=(float("nan"), 1.0, 2.0))
    with pytest.raises(ValueError, match="increase"):
        PushSpec(times_s=(30.0, 20.0, 36.0))


def test_push_limit_with_adaptation_survives_at_least_1_3_times_more():
    """Bisect the largest 0.3 s sideways push survived without margin-triggered adaptation; with it, the robot
    survives 1.3 times that push (one run; ``hexapod scenario push-limit`` bisects both ways)."""
    from backend.scenarios.push import push_limit, survives_push
    from robot_model import REFERENCE

    without = push_limit(REFERENCE, adapt=False, low_n=600.0, high_n=2600.0, tolerance_n=125.0)
    assert without["max_survived_force_n"] >= 600.0
    assert survives_push(REFERENCE, 1.3 * without["max_survived_force_n"], adapt=True)


def test_push_recovery_recording_shows_the_three_dips_and_a_replay_seeks_to_27_s():
    from mcap.reader import make_reader

    from tests.procs import client, free_port, running

    pushes = _recovery()["pushes"]
    with RECORDING.open("rb") as f:
        plot = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/stability"])]
    dips = []
    for push in pushes:  # each push's dip, in the 50 Hz recording (at most as deep as every tick saw it)
        before = [p["margin"] for p in plot if push["t_s"] - 0.5 <= p["t_s"] < push["t_s"]]
        window = [p["margin"] for p in plot if push["t_s"] <= p["t_s"] <= push["t_s"] + 2.0]
        assert min(window) >= push["min_margin"] - 1e-4
        dips.append((min(before), min(window)))
    assert dips[0][1] >= dips[1][1] >= dips[2][1]  # deeper with each push
    assert all(dip < before - 0.2 for before, dip in dips[1:])  # the 250 N push hardly shows at 50 Hz
    port = free_port()
    with (
        running(["replay", str(RECORDING), "--listen", f"tcp/127.0.0.1:{port}", "--paused"]) as replay,
        client(port, operator="viewer") as viewer,
    ):
        assert viewer.wait_for(lambda c: c.online and c.state is not None, 30.0), replay.log()
        viewer.replay_control("seek", t_s=27.0)
        assert viewer.wait_for(lambda c: c.state.t_s == pytest.approx(27.0, abs=0.03), 10.0), viewer.state.t_s
        viewer.replay_control("play")
        assert viewer.wait_for(lambda c: c.state.t_s > pushes[1]["t_s"] + 0.5, 15.0)  # through the second push
