"""State-feedback baseline: registry and round trip, compiled = Python loop, the pole
placement's margins and the measured decay of the closed loop against the design."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from test_compiled_loop import _assert_same, _both
from test_pid import STILL, OffsetReference

from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.scenarios import BUILTIN
from bbw_mj.runs.spec import RunSpec, spec_from_log
from controllers import FEEDBACK_CONTROLLERS, make_controller
from controllers.state_feedback import StateFeedbackController
from controllers.state_feedback_tuning import (
    StateFeedbackConfig,
    StateFeedbackLoop,
    _scaled,
    law_model,
    tune_state_feedback,
)

T = 1e-4
#: Rest, the 350 N hold of fast-apply near 313 N's travel, panic-stop's 600 N.
POINTS = ((0.0, 0.0), (0.0988, 313.3), (0.1186, 600.0))


@pytest.fixture(scope="module")
def profile():
    return load_feel_profile("conventional")


def test_registered_and_round_trips_through_a_log(tmp_path):
    assert "state-feedback" in FEEDBACK_CONTROLLERS
    out = tmp_path / "sf"
    r = subprocess.run([sys.executable, "-m", "bbw_mj.cli", "run", "--controller",
                        "state-feedback", "--duration", "0.05", "--no-plots", "--quiet",
                        "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    spec = spec_from_log(out / "run.mcap")
    assert spec.controller == "state-feedback"
    ctl = spec.build_controller()
    assert isinstance(ctl, StateFeedbackController)
    assert ctl.config == StateFeedbackConfig()
    again = RunSpec.from_tables(*spec.to_tables())
    assert np.array_equal(again.build_controller().params, ctl.params)


def test_bad_option_is_a_parameter_error(reference_testbed):
    from bbw_mj.errors import ParameterError
    with pytest.raises(ParameterError, match="oil_column_damping"):
        make_controller("state-feedback", reference_testbed, T, oil_column_damping=1.5)
    with pytest.raises(ParameterError, match="tuning_points"):
        StateFeedbackConfig(tuning_points=((0.0, -5.0),))


@pytest.mark.parametrize("setting", ["ideal", "realistic"])
def test_compiled_loop_is_bit_identical(reference_testbed, profile, setting):
    spec = RunSpec.for_setting(reference_testbed, profile, BUILTIN["fast-apply"],
                               controller="state-feedback", setting=setting)
    a, b = _both(spec, 0.12)
    _assert_same(a, b)
    assert np.ptp(b["piston_position"]) > 1e-4
    assert set(b.terms) >= {"force_term", "p_term", "i_term"}


@pytest.fixture(scope="module")
def tuning(reference_testbed):
    return tune_state_feedback(reference_testbed, T, StateFeedbackConfig(tuning_points=POINTS))


def test_margins_are_those_of_the_loop_transfer_function(reference_testbed, tuning):
    """At every point and direction the Nyquist gain margin of L(z) is the gain at which
    the closed loop's poles leave the unit circle (1.01 × unstable, 0.99 × stable), and
    the design meets 6 dB / 45°."""
    cfg = tuning.config
    for plant, pair in zip(tuning.plants, tuning.point_margins):
        for d, m in zip((1, -1), pair):
            loop = StateFeedbackLoop(plant, T, d, law_model(reference_testbed, T, cfg, plant))
            assert m == loop.margins(tuning.gains)
            assert m.stable and m.gain_margin_db >= 6.0 and m.phase_margin_deg >= 45.0
            k = 10 ** (m.gain_margin_db / 20)
            rho = [np.max(np.abs(loop.poles(_scaled(tuning.gains, f * k)))) for f in (0.99, 1.01)]
            assert rho[0] < 1.0 < rho[1]
            assert abs(loop.gain_interval_db(tuning.gains)[1] - m.gain_margin_db) < 1e-3


def test_closed_loop_has_the_designed_poles(reference_testbed, tuning):
    """The analysis loop (observer, hold, each direction) has a pole within 8 % (s-plane
    distance) of each designed one: the design takes the mean of the two directions'
    input vectors (G₊/G₋ = 1.07); measured 0.9–1.4 % (extend), 1.1–6.1 % (retract)."""
    for d in (1, -1):
        loop = StateFeedbackLoop(tuning.plants[0], T, d,
                                 law_model(reference_testbed, T, tuning.config, tuning.plants[0]))
        z = loop.poles(tuning.gains)
        s_cl = np.log(z[np.abs(z) > 1e-12].astype(complex)) / T   # (unused high-pass: z = 0)
        for p in tuning.design_poles:
            assert np.min(np.abs(s_cl - p)) < 0.08 * abs(p), (d, p)


def test_measured_decay_of_a_small_step_is_the_design(reference_testbed, profile):
    """−0.2 mm step of the piston reference at rest on the MuJoCo rig (Coulomb friction
    off, as in the linear model): the error's decay rate, fitted over 50–120 ms after the
    step, where the slowest designed pole (the integral's) dominates, is that pole's."""
    tb = reference_testbed.replace(**{"friction.coulomb": 0.0})
    ctl = StateFeedbackController(tb, T)
    step, t0 = -0.2e-3, 0.01
    r = simulate(tb, profile, STILL, OffsetReference(ctl, t0, step), duration=0.14)
    assert r.warnings == {}
    t = r["time"]
    e = r["piston_position"] - (tb.geometry.s_k0 + step)
    win = (t > t0 + 0.05) & (t < t0 + 0.12)
    rate = -np.polyfit(t[win], np.log(np.abs(e[win])), 1)[0]
    designed = -max(p.real for p in ctl.tuning.design_poles)
    assert abs(rate / designed - 1) < 0.10, (rate, designed)
