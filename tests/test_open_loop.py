"""Open-loop valve player: programs, saturation, the command reaching data.ctrl."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bbw_mj.errors import ParameterError
from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.scenarios import Scenario
from bbw_mj.signals import Measurement, Reference
from controllers import CONTROLLERS, make_controller
from controllers.base import Controller
from controllers.open_loop import (
    ChirpProgram,
    OpenLoopValve,
    SampledProgram,
    StepProgram,
    as_program,
)

T = 1e-4
REF = Reference(0.0, 0.0, (0.0,) * 4, (0.048, 0.0, 0.0, 0.0), "stick")


def play(ctrl, n):
    """(valve, unsaturated) for n control samples outside the simulator."""
    m = Measurement(0.0, 0.0, 0.0, 0.0, 0.0)
    ctrl.reset(m, REF)
    cmds = [ctrl.update(m, REF) for _ in range(n)]
    return np.array([c.valve for c in cmds]), np.array([c.valve_unsaturated for c in cmds])


def still(duration):
    return Scenario("still", duration, "ramps", (0.0, 1.0), (0.0, 0.0))


@pytest.fixture(scope="module")
def profile():
    return load_feel_profile("conventional")


def test_steps_reach_the_plant_exactly(reference_testbed, profile):
    steps = [(0.0, 0.1), (0.01234, -0.3), (0.02, -1.5)]
    ctrl = make_controller("open-loop", None, T, program=steps)
    assert isinstance(ctrl, Controller) and ctrl.model is None and "open-loop" in CONTROLLERS
    r = simulate(reference_testbed, profile, still(0.03), ctrl)   # model None: plant testbed
    assert r.warnings == {}
    k = np.arange(r["time"].size)
    # Independent expectation: a step at t_i acts from sample ceil(t_i/T).
    first = [math.ceil(t / T - 1e-6) for t, _ in steps]
    expected = np.select([k >= first[2], k >= first[1], k >= first[0]], [-1.5, -0.3, 0.1], 0.0)
    assert first[1] == 124
    np.testing.assert_array_equal(r["valve_command_unsaturated"], expected)
    np.testing.assert_array_equal(r["valve_command"], np.clip(expected, -1.0, 1.0))
    # The plant's valve opening over (t_{k−1}, t_k] is what data.ctrl held: the command of k−1.
    np.testing.assert_array_equal(r["valve_opening"][1:], r["valve_command"][:-1])
    # And it moved the piston accordingly: out, then in.
    s = r["piston_position"]
    assert s[123] > s[0] and s[-1] < s[199] < s[123]


def test_chirp_frequency_content():
    prog = ChirpProgram(f0_hz=10.0, f1_hz=200.0, amplitude=0.3, duration_s=0.5, start_s=0.01)
    n = int(round(0.53 / T)) + 1
    u, raw = play(OpenLoopValve(T, prog), n)
    t = np.arange(n) * T
    np.testing.assert_array_equal(u, raw)                      # |U| <= 0.3: no clipping
    assert np.max(np.abs(u)) <= 0.3 + 1e-12 and np.max(np.abs(u)) > 0.299
    assert np.all(u[t < 0.01 - 1e-9] == 0.0) and np.all(u[t > 0.51 + 1e-9] == 0.0)
    assert abs(u[100]) < 1e-12                                 # starts at 0 (phase −90°)
    # Instantaneous frequency from the zero crossings against f0 + (f1 − f0)·τ/T.
    sweep = (t >= 0.01) & (t <= 0.51)
    ts, us = t[sweep], u[sweep]
    i = np.flatnonzero(us[:-1] * us[1:] < 0)
    tc = ts[i] - us[i] * T / (us[i + 1] - us[i])
    mid, f_meas = 0.5 * (tc[1:] + tc[:-1]), 0.5 / np.diff(tc)
    f_law = np.array([prog.frequency(x) for x in mid])
    assert np.max(np.abs(f_meas / f_law - 1)) < 0.02
    # Spectrum: the energy lies in the swept band.
    spec = np.abs(np.fft.rfft(us)) ** 2
    f = np.fft.rfftfreq(us.size, T)
    band = (f >= 8.0) & (f <= 205.0)
    assert spec[band].sum() / spec.sum() > 0.97
    # Logarithmic sweep: the law of scipy.signal.chirp.
    log = ChirpProgram(10.0, 1000.0, 1.0, 1.0, method="logarithmic")
    assert log.frequency(0.5) == pytest.approx(100.0)


def test_chirp_saturates_and_reaches_the_plant(reference_testbed, profile):
    prog = ChirpProgram(f0_hz=50.0, f1_hz=150.0, amplitude=1.5, duration_s=0.02, offset=-0.2)
    ctrl = OpenLoopValve(T, prog)
    r = simulate(reference_testbed, profile, still(0.02), ctrl)
    expected = np.array([prog.value(k * T, T) for k in range(r["time"].size)])
    np.testing.assert_array_equal(r["valve_command_unsaturated"], expected)
    np.testing.assert_array_equal(r["valve_command"], np.clip(expected, -1, 1))
    np.testing.assert_array_equal(r["valve_opening"][1:], r["valve_command"][:-1])
    assert np.min(expected) < -1.0 and np.max(expected) > 1.0
    assert r.warnings == {}


def test_sampled_sequence_and_hold():
    vals = np.linspace(-1.2, 1.2, 50)
    u, raw = play(OpenLoopValve(T, vals), 60)                  # array: one value per sample
    np.testing.assert_array_equal(raw[:50], vals)
    np.testing.assert_array_equal(raw[50:], 0.0)
    np.testing.assert_array_equal(u, np.clip(raw, -1, 1))
    prog = SampledProgram([0.1, 0.2, 0.3], sample_time_s=3 * T, start_s=2 * T)
    _, raw = play(OpenLoopValve(T, prog), 13)
    np.testing.assert_array_equal(raw, [0, 0, .1, .1, .1, .2, .2, .2, .3, .3, .3, 0, 0])


def test_program_forms_and_errors():
    assert isinstance(as_program([(0.0, 0.5)]), StepProgram)
    assert isinstance(as_program([0.1, 0.2]), SampledProgram)
    assert StepProgram(((0.0, 0.5), (0.001, -0.5))).value(0.001, T) == -0.5
    assert StepProgram(((0.002, 0.5),)).value(0.001, T) == 0.0
    with pytest.raises(ParameterError):
        StepProgram(((0.01, 0.1), (0.005, 0.2)))
    with pytest.raises(ParameterError):
        ChirpProgram(0.0, 10.0, 1.0, 1.0)
    with pytest.raises(ParameterError):
        OpenLoopValve(0.0, [(0.0, 0.1)])
    with pytest.raises(ParameterError):
        make_controller("bang-bang", None, T)
