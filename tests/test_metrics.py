"""Online metrics equal the same figures computed from the arrays with numpy."""

from __future__ import annotations

import numpy as np
import pytest

from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.loop.metrics import compute_metrics, feel_force_residual
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.scenarios import BUILTIN
from controllers.feedback_linearization import FeedbackLinearizingController


def test_online_metrics_match_numpy(reference_testbed):
    prof = load_feel_profile("conventional")
    r = simulate(reference_testbed, prof, BUILTIN["fast-apply"],
                 FeedbackLinearizingController(reference_testbed, 1e-4), duration=0.25)
    m = r.metrics
    e = r["tracking_error"]
    assert m["peak_piston_error_m"] == np.abs(e).max()
    assert m["rms_piston_error_m"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
    assert m["p1_max_Pa"] == r["p1"].max() and m["stroke_min_m"] == r["piston_position"].min()
    res = feel_force_residual(r, prof)
    moving = res[np.isfinite(res)]
    assert m["feel_force_residual_rms_N"] == pytest.approx(np.sqrt(np.mean(moving ** 2)), rel=1e-9)
    assert m["feel_force_residual_peak_N"] == pytest.approx(np.abs(moving).max(), rel=1e-9)
    # Recomputing from the arrays through the sink gives the same dict.
    r.metrics = None
    again = compute_metrics(r, prof)
    assert again == pytest.approx(m, rel=1e-12)
