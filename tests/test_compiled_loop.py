"""The compiled sample loop (bbw_mj.loop.compiled) equals the Python loop bit for bit.

Both run the same compiled blocks on the same arrays; what differs is who calls them
and when the sinks see a sample.  Checked: every channel, every controller term and
every metric for feedback linearization, PI and the open-loop player in the ideal and
the realistic setting; the MCAP file byte for byte; the divergence messages; and that
a controller without a compiled form still runs (in Python).
"""

from __future__ import annotations

import numpy as np
import pytest

from bbw_mj import RunSpec
from bbw_mj.errors import SimulationDiverged
from bbw_mj.loop.channels import CHANNELS
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.scenarios import BUILTIN, Scenario
from bbw_mj.controllers.open_loop import OpenLoopValve, StepProgram


@pytest.fixture(scope="module")
def profile():
    from bbw_mj.feel.profile import load_feel_profile
    return load_feel_profile("conventional")


def _both(spec, duration, controller=None, **kw):
    out = []
    for compiled in (False, True):
        ctl = controller() if controller else spec.build_controller()
        out.append(simulate(spec.testbed, spec.feel, spec.scenario, ctl, sensors=spec.sensors,
                            controller_testbed=spec.controller_model, duration=duration,
                            compiled=compiled, **kw))
    return out


def _assert_same(a, b):
    assert a.info["compiled"] is False and b.info["compiled"] is True
    assert list(a.channels) == list(b.channels) == list(CHANNELS)
    for name in CHANNELS:
        assert np.array_equal(a.channels[name], b.channels[name]), name
    assert list(a.terms) == list(b.terms)
    for name in a.terms:
        assert np.array_equal(a.terms[name], b.terms[name], equal_nan=True), name
    assert list(a.metrics.items()) == list(b.metrics.items())
    assert a.cavitation_steps == b.cavitation_steps and a.warnings == b.warnings


@pytest.mark.parametrize("setting", ["ideal", "realistic"])
@pytest.mark.parametrize("controller", ["feedback-linearization", "pid",
                                        "adaptive-feedback-linearization"])
def test_compiled_loop_is_bit_identical(reference_testbed, profile, controller, setting):
    spec = RunSpec.for_setting(reference_testbed, profile, BUILTIN["fast-apply"],
                               controller=controller, setting=setting)
    a, b = _both(spec, 0.12)        # > one chunk (500 samples) and a partial one
    _assert_same(a, b)
    assert np.ptp(b["piston_position"]) > 1e-4          # it braked
    if controller == "adaptive-feedback-linearization":  # the estimates moved
        assert np.any(b.terms["adapting"] == 3.0) and np.ptp(b.terms["theta_2"]) > 0.0


@pytest.mark.parametrize("setting", ["ideal", "realistic"])
def test_compiled_open_loop_player_is_bit_identical(reference_testbed, profile, setting):
    spec = RunSpec.for_setting(reference_testbed, profile, BUILTIN["slow-apply"],
                               setting=setting)
    program = StepProgram(((0.0, 0.0), (0.02, -0.2), (0.05, 0.15)))
    a, b = _both(spec, 0.08, controller=lambda: OpenLoopValve(1e-4, program))
    _assert_same(a, b)
    assert set(np.unique(b["valve_command"])) == {0.0, -0.2, 0.15}


def test_the_log_is_the_same_file(reference_testbed, profile, tmp_path):
    from bbw_mj.logs.mcap import McapSink
    spec = RunSpec.for_setting(reference_testbed, profile, BUILTIN["fast-apply"],
                               setting="realistic")
    files = []
    for compiled in (False, True):
        path = tmp_path / f"{compiled}.mcap"
        sink = McapSink(path, units=CHANNELS, attachments={}, metadata={"case": "same"})
        simulate(spec.testbed, spec.feel, spec.scenario, spec.build_controller(),
                 sensors=spec.sensors, controller_testbed=spec.controller_model,
                 duration=0.06, sinks=[sink], record=False, compiled=compiled)
        files.append(path.read_bytes())
    assert files[0] == files[1] and len(files[0]) > 10_000


def test_divergences_are_reported_alike(reference_testbed, profile):
    absurd = Scenario("absurd", 0.05, "ramps", (0.0, 0.01, 0.02), (0.0, 0.0, 1e18))
    spec = RunSpec.for_setting(reference_testbed, profile, absurd, controller="pid")
    messages = []
    for compiled in (False, True):
        with pytest.raises(SimulationDiverged) as info:
            simulate(spec.testbed, spec.feel, spec.scenario, spec.build_controller(),
                     duration=0.05, compiled=compiled)
        messages.append((str(info.value), info.value.time_s))
    assert messages[0] == messages[1]


def test_a_controller_without_compiled_form_runs_in_python(reference_testbed, profile):
    from bbw_mj.controllers.feedback_linearization import FeedbackLinearizingController

    class Mine:                                       # a user's controller: Python only
        """The protocol in Python, delegating the law to the built-in."""

        name = "mine"

        def __init__(self, model, period):
            self._law = FeedbackLinearizingController(model, period)
            self.period, self.model, self.config = period, model, None

        def reset(self, meas, ref):
            self._law.reset(meas, ref)

        def update(self, meas, ref):
            return self._law.update(meas, ref)

    class Overriding(FeedbackLinearizingController):  # its Python update is what it means
        def update(self, meas, ref):
            return super().update(meas, ref)

    class Same(FeedbackLinearizingController):         # nothing overridden: compiled
        pass

    spec = RunSpec.for_setting(reference_testbed, profile, BUILTIN["fast-apply"],
                               controller="feedback-linearization")
    b = simulate(spec.testbed, spec.feel, spec.scenario, spec.build_controller(), duration=0.03)
    assert b.info["compiled"] is True
    for ctl, compiled in ((Mine, False), (Overriding, False), (Same, True)):
        a = simulate(spec.testbed, spec.feel, spec.scenario, ctl(reference_testbed, 1e-4),
                     duration=0.03)
        assert a.info["compiled"] is compiled, ctl
        for name in CHANNELS:
            assert np.array_equal(a.channels[name], b.channels[name]), name


def test_ctrl_c_inside_a_sink_waits_for_the_end_of_its_chunk(reference_testbed, profile):
    """SIGINT while a sink writes a chunk: the chunk is written whole, then the run stops
    with KeyboardInterrupt and the sinks are finished as 'interrupted'."""
    import os
    import signal

    class Interrupting:
        def __init__(self):
            self.rows, self.status = 0, None

        def start(self, info):
            pass

        def samples(self, start, rows, terms, terms_of):
            if start == 500:
                os.kill(os.getpid(), signal.SIGINT)    # arrives inside this call
            for _ in rows:
                self.rows += 1

        def finish(self, status, message=""):
            self.status = status

    sink = Interrupting()
    spec = RunSpec.for_setting(reference_testbed, profile, BUILTIN["fast-apply"])
    with pytest.raises(KeyboardInterrupt):
        spec.simulate(sinks=[sink], record=False)
    assert sink.rows == 1000 and sink.status == "interrupted"    # two whole chunks
