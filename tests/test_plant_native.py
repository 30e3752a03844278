"""The compiled hydraulic callbacks give bit-identical runs to the Python ones."""

from __future__ import annotations

import numpy as np
import pytest

from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.presets import realistic
from bbw_mj.params.scenarios import BUILTIN
from bbw_mj.rig import plant_native
from controllers.feedback_linearization import FeedbackLinearizingController

pytestmark = pytest.mark.skipif(not plant_native.available(), reason="numba not installed")


@pytest.mark.parametrize("setting", ["ideal", "realistic-with-spool"])
def test_native_equals_python(reference_testbed, monkeypatch, setting):
    prof = load_feel_profile("conventional")
    if setting == "ideal":
        plant, model, sensors = reference_testbed, reference_testbed, None
    else:
        st = realistic(reference_testbed)
        plant, model, sensors = st.plant, st.controller_model, st.sensors
    runs = []
    for native in ("1", "0"):
        monkeypatch.setenv("BBW_MJ_NATIVE", native)
        runs.append(simulate(plant, prof, BUILTIN["panic-stop"], FeedbackLinearizingController(model, 1e-4),
                             duration=0.12, sensors=sensors))
    a, b = runs
    for name in a.channels:
        assert np.array_equal(a[name], b[name]), name
    assert a.cavitation_steps == b.cavitation_steps


def test_native_not_used_for_air_or_two_plants(reference_testbed):
    from bbw_mj.rig.plant import HydraulicCylinder
    from bbw_mj.rig.spec import build_model
    tb_air = reference_testbed.replace(**{"fluid.air_fraction": 0.01})
    assert not plant_native.supports(HydraulicCylinder(build_model(tb_air), tb_air))
    assert plant_native.supports(HydraulicCylinder(build_model(reference_testbed), reference_testbed))
