"""The loop: timing checks, sample-and-hold, sinks, divergence detection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bbw_mj.errors import ParameterError, SimulationDiverged
from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.loop.simulate import simulate
from bbw_mj.loop.timing import LoopTiming
from bbw_mj.params.scenarios import BUILTIN
from bbw_mj.signals import Command


class Recorder:
    def __init__(self):
        self.started = self.finished = None
        self.samples = 0

    def start(self, info):
        self.started = info

    def sample(self, index, values, terms):
        assert index == self.samples
        self.samples += 1

    def finish(self, status, message=""):
        self.finished = (status, message)


class Scripted:
    """Counts its calls and returns a scripted valve command."""

    name = "scripted"
    model = None

    def __init__(self, period, fn):
        self.period, self.fn, self.calls, self.times = period, fn, 0, []

    def reset(self, meas, ref):
        pass

    def update(self, meas, ref):
        self.calls += 1
        self.times.append(meas.time)
        u = self.fn(meas.time)
        return Command(max(-1.0, min(1.0, u)) if u == u else u, u, {"u": u})


@pytest.fixture(scope="module")
def profile():
    return load_feel_profile("conventional")


def test_timing_must_be_whole_multiple():
    with pytest.raises(ParameterError, match="whole multiple"):
        LoopTiming(1.25e-6, 1.1e-4 + 3e-7)
    assert LoopTiming(1.25e-6, 1e-4).substeps == 80


def test_once_per_period_and_held(reference_testbed, profile):
    T = 2e-4
    ctl = Scripted(T, lambda t: 0.05 * math.sin(200 * t))
    rec = Recorder()
    r = simulate(reference_testbed, profile, BUILTIN["fast-apply"], ctl, control_period=T,
                 duration=0.02, sinks=[rec])
    n = int(round(0.02 / T)) + 1
    assert ctl.calls == n == rec.samples == len(r["time"])
    np.testing.assert_allclose(ctl.times, np.arange(n) * T, atol=1e-15)
    # The plant saw exactly the held command (ideal valve: opening = command of the period).
    np.testing.assert_array_equal(r["valve_opening"][1:], r["valve_command"][:-1])
    assert rec.finished == ("ok", "")


def test_profile_travel_beyond_testbed(reference_testbed, profile):
    short = reference_testbed.replace(**{"geometry.travel_max": 0.1})
    with pytest.raises(ParameterError, match="needs more travel"):
        simulate(short, profile, BUILTIN["fast-apply"], Scripted(1e-4, lambda t: 0.0), duration=0.01)


def test_divergence_stops_with_time_and_state(reference_testbed, profile):
    ctl = Scripted(1e-4, lambda t: float("nan") if t >= 0.005 else 0.0)
    rec = Recorder()
    with pytest.raises(SimulationDiverged) as info:
        simulate(reference_testbed, profile, BUILTIN["fast-apply"], ctl, duration=0.05, sinks=[rec])
    err = info.value
    assert err.time_s == pytest.approx(0.005, abs=1e-9)   # the very sample it happened
    assert "non-finite valve command" in str(err) and "p1" in err.state
    assert rec.finished[0] == "diverged" and "0.005" in rec.finished[1]


def test_mujoco_reset_is_a_divergence(reference_testbed, profile):
    """An absurd force makes MuJoCo reset the state (BADQACC): stopped, not hidden.

    (The hydraulics themselves stay finite even with a 100 µs physics step and
    bang-bang valve commands: the implicit pressure update is unconditionally stable.)"""
    from bbw_mj.params.scenarios import Scenario
    absurd = Scenario("absurd", 0.05, "ramps", (0.0, 0.01, 0.02), (0.0, 0.0, 1e18))
    with pytest.raises(SimulationDiverged) as info:
        simulate(reference_testbed, profile, absurd, Scripted(1e-4, lambda t: 0.0), duration=0.05)
    assert "BADQACC" in str(info.value) or "non-finite" in str(info.value)
    assert 0.01 < info.value.time_s <= 0.02 + 1e-4


def test_seal_friction_channel_is_eq3_while_sliding(reference_testbed, profile):
    from bbw_mj.controllers.feedback_linearization import FeedbackLinearizingController
    r = simulate(reference_testbed, profile, BUILTIN["fast-apply"],
                 FeedbackLinearizingController(reference_testbed, 1e-4), duration=0.25)
    v, f = r["piston_velocity"], r["seal_friction"]
    fr = reference_testbed.friction
    sliding = np.abs(v) > 0.01
    assert sliding.sum() > 500
    expect = -(fr.viscous * v + fr.coulomb * np.sign(v))
    np.testing.assert_allclose(f[sliding], expect[sliding], rtol=0.01)


def test_sensors_in_the_last_substep_only_change_nothing(reference_testbed):
    """The loop lets MuJoCo compute sensors only in a period's last physics step: the
    state and the sensors read at the sample are those of computing them every step."""
    import mujoco

    from bbw_mj.rig.accessor import Rig
    from bbw_mj.rig.spec import build_model
    from bbw_mj.rig.stepping import steps_with_sensors
    model = build_model(reference_testbed)
    runs = []
    for skip in (False, True):
        data = mujoco.MjData(model)
        rig = Rig(model, data, reference_testbed)
        rig.reset_to_rest()
        data.xfrc_applied[model.body("pad").id, 0] = 150.0
        for k in range(40):                     # 40 periods of 10 steps
            data.ctrl[rig.plant.actuator_id] = -0.3 if k < 20 else 0.2
            if skip:
                rig.step_period(10)
            else:
                steps_with_sensors(rig.physics(), 10)
        runs.append(data)
    a, b = runs
    for name in ("qpos", "qvel", "act", "qacc", "sensordata", "efc_force"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.sensordata.any()
