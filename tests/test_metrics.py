"""Online metrics equal the same figures computed from the arrays with numpy."""

from __future__ import annotations

import numpy as np
import pytest

from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.loop.metrics import compute_metrics, feel_force_residual
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.scenarios import BUILTIN
from bbw_mj.controllers.feedback_linearization import FeedbackLinearizingController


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


# ---------------------------------------------------------------- compiled block


def reference_metrics(ch, period, profile):
    """The online metrics as plain Python (the sink before it was compiled)."""
    import math

    from bbw_mj.loop.metrics import MIN_FEEL_SPEED, SATURATION
    a = {"peak_e": 0.0, "t_peak": 0.0, "sum_e2": 0.0, "peak_te": 0.0, "sum_te2": 0.0,
         "peak_u": 0.0, "n_sat": 0, "p1_min": math.inf, "p1_max": -math.inf,
         "p2_min": math.inf, "p2_max": -math.inf, "peak_f": 0.0, "peak_q": 0.0,
         "peak_v": 0.0, "s_min": math.inf, "s_max": -math.inf, "travel_max": -math.inf,
         "pad_max": -math.inf, "gap_max": 0.0, "res_n": 0, "res_sum2": 0.0, "res_peak": 0.0}
    hist = []

    def residual(row, speed):
        _, s, force = row
        if speed > MIN_FEEL_SPEED:
            st, sign = profile.apply, 1.0
        elif speed < -MIN_FEEL_SPEED:
            st, sign = profile.release, -1.0
        else:
            return
        s = min(max(s, 0.0), profile.s_max)
        law = float(st.spring_force(s) + sign * st.coulomb_force(s) + st.damping(s) * speed)
        r = force - law
        a["res_n"] += 1
        a["res_sum2"] += r * r
        a["res_peak"] = max(a["res_peak"], abs(r))

    n = len(ch["time"])
    for k in range(n):
        v = {name: float(x[k]) for name, x in ch.items()}
        e = v["tracking_error"]
        if abs(e) > a["peak_e"]:
            a["peak_e"], a["t_peak"] = abs(e), v["time"]
        a["sum_e2"] += e * e
        te = v["pedal_travel"] - v["travel_feel"]
        a["peak_te"] = max(a["peak_te"], abs(te))
        a["sum_te2"] += te * te
        a["peak_u"] = max(a["peak_u"], abs(v["valve_command"]))
        a["n_sat"] += abs(v["valve_command_unsaturated"]) >= SATURATION
        a["p1_min"], a["p1_max"] = min(a["p1_min"], v["p1"]), max(a["p1_max"], v["p1"])
        a["p2_min"], a["p2_max"] = min(a["p2_min"], v["p2"]), max(a["p2_max"], v["p2"])
        a["peak_f"] = max(a["peak_f"], abs(v["piston_force"]))
        a["peak_q"] = max(a["peak_q"], abs(v["flow_1"]), abs(v["flow_2"]))
        a["peak_v"] = max(a["peak_v"], abs(v["piston_velocity"]))
        s = v["piston_position"]
        a["s_min"], a["s_max"] = min(a["s_min"], s), max(a["s_max"], s)
        a["travel_max"] = max(a["travel_max"], v["pedal_travel"])
        a["pad_max"] = max(a["pad_max"], v["pad_force"])
        a["gap_max"] = max(a["gap_max"], v["loop_gap"])
        if profile is not None:
            hist.append((v["time"], v["pedal_travel"], v["pad_force_measured"]))
            if len(hist) == 2:
                residual(hist[0], (hist[1][1] - hist[0][1]) / (hist[1][0] - hist[0][0]))
            elif len(hist) == 3:
                residual(hist[1], (hist[2][1] - hist[0][1]) / (hist[2][0] - hist[0][0]))
                hist.pop(0)
    if profile is not None and len(hist) == 2:
        residual(hist[1], (hist[1][1] - hist[0][1]) / (hist[1][0] - hist[0][0]))
    m = max(n, 1)
    out = [a["peak_e"], math.sqrt(a["sum_e2"] / m), a["t_peak"], a["peak_te"],
           math.sqrt(a["sum_te2"] / m), a["peak_u"], a["n_sat"] * period, a["p1_min"],
           a["p1_max"], a["p2_min"], a["p2_max"], a["peak_f"], a["peak_q"], a["peak_v"],
           a["s_min"], a["s_max"], a["travel_max"], a["pad_max"], a["gap_max"], 0.0, 0.0]
    if profile is not None:
        k = a["res_n"]
        out += [math.sqrt(a["res_sum2"] / k) if k else 0.0, a["res_peak"]]
    return [float(x) for x in out]


def synthetic_channels(n, seed):
    """Channels with apply, hold and release of the pad, NaNs, saturation and ties."""
    from bbw_mj.loop.metrics import SAMPLE_CHANNELS
    gen = np.random.default_rng(seed)
    t = np.arange(n) * 1e-4
    ch = {name: gen.normal(0.0, 1.0, n) for name in SAMPLE_CHANNELS}
    ch["time"] = t
    x = np.clip(np.sin(np.pi * t / max(t[-1], 1e-4)) * 1.3 - 0.15, -0.01, None)
    ch["pedal_travel"] = 0.1 * x + gen.normal(0.0, 1e-6, n)
    ch["pad_force_measured"] = 400.0 * x + gen.normal(0.0, 1.0, n)
    ch["valve_command_unsaturated"] = gen.uniform(-1.2, 1.2, n)
    ch["valve_command"] = np.clip(ch["valve_command_unsaturated"], -1.0, 1.0)
    if n > 20:
        ch["p1"][5] = ch["loop_gap"][7] = ch["piston_force"][9] = np.nan
        ch["flow_2"][10:20] = ch["flow_1"][10:20]
    return ch


#: Metrics that evaluate eq. (1)'s law: the sink uses the solver's compiled kernel (the
#: law the solver integrates), the reference the profile's numpy functions, whose SIMD
#: expm1/pow differ from the C library's in the last bits.
LAW_METRICS = ("feel_force_residual_rms_N", "feel_force_residual_peak_N")


def assert_metrics_equal(got: dict, want: list) -> None:
    """Every metric bit for bit, but the two of eq. (1)'s law within 4e-15 relative."""
    assert len(got) == len(want)
    for (name, g), w in zip(got.items(), want):
        if name in LAW_METRICS:
            assert g == pytest.approx(w, rel=4e-15, abs=0.0), name
        else:
            assert np.float64(g).view(np.uint64) == np.float64(w).view(np.uint64), name


@pytest.mark.parametrize("feel", [None, "conventional", "soft-long", "firm-short"])
def test_compiled_metrics_equal_the_python_sink_bit_for_bit(feel):
    from bbw_mj.loop.metrics import metrics_from_channels
    prof = load_feel_profile(feel) if feel else None
    for n, seed in ((1, 0), (2, 1), (3, 2), (3000, 3)):
        ch = synthetic_channels(n, seed)
        got = metrics_from_channels(ch, 1e-4, prof)
        want = reference_metrics(ch, 1e-4, prof)
        assert_metrics_equal(got, want)


def test_compiled_metrics_of_a_run_bit_for_bit(reference_testbed):
    from bbw_mj import RunSpec
    prof = load_feel_profile("soft-long")
    r = RunSpec.for_setting(reference_testbed, prof, BUILTIN["panic-stop"], setting="realistic",
                            duration=0.12).simulate()
    want = reference_metrics(r.channels, r.timing.control_period, prof)
    want[-4:-2] = [float(r.cavitation_steps), float(sum(r.warnings.values()))]
    assert_metrics_equal(r.metrics, want)


def test_metrics_state_layout():
    from bbw_mj.loop import metrics as M
    state = M.metrics_state()
    assert state.dtype == M.METRICS_STATE and state.shape == (1,)
    assert state["p1_min"][0] == np.inf and state["travel_max"][0] == -np.inf
    assert state["samples"][0] == 0.0
    M.metrics_sample(state, 0.5, -2e-4, 0.01, 0.0, 0.3, 1.5, 1e5, 2e5, 10.0, 1e-6, -3e-6,
                     0.02, 0.004, 50.0, 1e-9)
    assert (state["samples"][0], state["peak_error"][0], state["time_of_peak_error"][0],
            state["saturated_samples"][0], state["peak_flow"][0]) == (1.0, 2e-4, 0.5, 1.0, 3e-6)
    params = M.metrics_params(load_feel_profile("conventional"))
    assert params["travel_limit"][0] == load_feel_profile("conventional").s_max
    assert M.feel_sample(params, state, 0.0, 0.0, 0.0)[0] == 0.0    # nothing due yet
    sign, s, speed, force = M.feel_sample(params, state, 1e-4, 1e-6, 5.0)
    assert (sign, s, speed, force) == (1.0, 0.0, 1e-6 / 1e-4, 0.0)
    assert M.feel_finish(params, state)[:3] == (1.0, 1e-6, 1e-6 / 1e-4)
    assert M.feel_finish(params, state)[0] == 0.0                   # once


@pytest.mark.parametrize("feel", ["conventional", "soft-long", "firm-short"])
def test_compiled_feel_law_is_the_profiles_to_rounding(feel):
    """metrics_feel_sample (the solver's compiled kernel) gives the sink's residual
    at the same points, within rounding of the numpy law."""
    from bbw_mj.feel.solver import pedal_feel_params
    from bbw_mj.loop import metrics as M
    prof = load_feel_profile(feel)
    ch = synthetic_channels(3000, 4)
    sink = M.MetricsSink(prof)
    sink.start({"control_period": 1e-4})
    params, fp, state = M.metrics_params(prof), pedal_feel_params(prof), M.metrics_state()
    for k in range(3000):
        sink.sample(k, {name: float(x[k]) for name, x in ch.items()})
        M.metrics_feel_sample(params, fp, state, ch["time"][k], ch["pedal_travel"][k],
                              ch["pad_force_measured"][k])
    sink.finish("ok")
    M.metrics_feel_finish(params, fp, state)
    assert state["residual_samples"][0] == sink.state["residual_samples"][0] > 2000
    for name in ("residual_sum2", "residual_peak"):
        assert state[name][0] == pytest.approx(sink.state[name][0], rel=1e-12)
