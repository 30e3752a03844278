"""Driver force scenarios: built-in shapes, CSV replay and TOML definitions, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from bbw_mj.errors import ParameterError
from bbw_mj.params.scenarios import BUILTIN, load_scenario


def test_fast_apply_shape():
    sc = BUILTIN["fast-apply"]
    assert sc.duration == 2.7
    f = sc.force(np.array([0.0, 0.05, 0.125, 0.2, 0.4, 0.6, 1.5, 2.4, 2.7]))
    np.testing.assert_allclose(f, [0, 0, 175, 350, 350, 350, 175, 0, 0], atol=1e-9)
    # raised cosine: zero slope at both ends of a ramp
    h = 1e-6
    for t in (0.05 + h, 0.2 - h):
        assert abs(sc.force_at(t + h) - sc.force_at(t - h)) / (2 * h) < 1.0


def test_other_builtins():
    assert BUILTIN["slow-apply"].force_at(1.55) == pytest.approx(350.0)
    assert BUILTIN["slow-apply"].duration == 4.0
    panic = BUILTIN["panic-stop"]
    assert panic.force_at(0.13) == pytest.approx(600.0)
    assert panic.force_at(0.05) == 0.0  # 0 → 600 N in 80 ms
    sine = BUILTIN["sine"]
    t = np.linspace(1.0, 2.0, 2001)
    assert sine.force(t).mean() == pytest.approx(150.0, abs=0.5)
    assert np.ptp(sine.force(t)) == pytest.approx(160.0, abs=0.5)


def write(tmp_path, text, name="trace.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_csv_replay_resampled(tmp_path):
    p = write(tmp_path, "# recorded on the rig\ntime_s,force_N\n0,0\n0.1,100\n0.3,100\n0.5,0\n")
    sc = load_scenario(p)
    assert sc.kind == "trace" and sc.duration == 0.5
    np.testing.assert_allclose(sc.force(np.array([0.05, 0.2, 0.4])), [50, 100, 50])
    assert sc.source == str(p)


@pytest.mark.parametrize("text, pattern", [
    ("t,F\n0,0\n1,1\n", "bad CSV header"),
    ("time_s,force_N\n0,0\n", "too few"),
    ("time_s,force_N\n0,0\n0.1,abc\n", "not a number"),
    ("time_s,force_N\n0,0\n0.1\n", "wrong number of columns"),
    ("time_s,force_N\n0,0\n0.2,1\n0.1,2\n", "strictly increasing"),
    ("time_s,force_N\n0,0\n0.1,nan\n", "finite"),
    ("time_s,force_N\n0,0\n0.1,90000\n", "5000"),
    ("", "bad CSV header"),
])
def test_csv_errors_name_file_and_place(tmp_path, text, pattern):
    p = write(tmp_path, text)
    with pytest.raises(ParameterError, match=pattern) as info:
        load_scenario(p)
    assert str(p) in str(info.value)


def test_missing_csv(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        load_scenario(tmp_path / "none.csv")


def test_toml_scenario_round_trip(tmp_path):
    import tomli_w
    table = BUILTIN["fast-apply"].to_table()
    p = tmp_path / "s.toml"
    p.write_text(tomli_w.dumps(table))
    sc = load_scenario(p)
    t = np.linspace(0, 2.7, 500)
    np.testing.assert_array_equal(sc.force(t), BUILTIN["fast-apply"].force(t))
    p.write_text(tomli_w.dumps({**table, "colour": "red"}))
    with pytest.raises(ParameterError, match="unknown field"):
        load_scenario(p)
    p.write_text(tomli_w.dumps({**table, "duration": -1.0}))
    with pytest.raises(ParameterError, match="duration"):
        load_scenario(p)


def test_unknown_name():
    with pytest.raises(ParameterError, match="unknown scenario.*fast-apply"):
        load_scenario("fast-aply")


def test_scalar_fast_path_equals_the_vector_form():
    """force_at (plain floats, used by the loop) is force() at every time, breakpoints too."""
    from bbw_mj.params.scenarios import Scenario
    trace = Scenario("trace", 1.0, "trace", (0.0, 0.1, 0.5, 1.0), (0.0, 100.0, -20.0, 5.0))
    for sc in [*BUILTIN.values(), trace]:
        t = np.concatenate([np.linspace(-0.1, sc.duration + 0.1, 4001), sc.times])
        fast = np.array([sc.force_at(x) for x in t])
        np.testing.assert_allclose(fast, sc.force(t), rtol=0, atol=1e-12, err_msg=sc.name)


# ---------------------------------------------------------------- compiled block


def reference_force_at(sc, t):
    """Scalar F_p(t) as plain Python (the code before it was compiled)."""
    import bisect
    import math
    t = float(t)
    if sc.kind == "sine":
        mean, amp, freq, start = sc.sine
        if t < start:
            return 0.0
        ramp = min(max((t - start) / max(1e-9, 1.0 / freq), 0.0), 1.0)
        shaped = 0.5 - 0.5 * math.cos(math.pi * ramp)
        return shaped * mean + shaped * amp * math.sin(2 * math.pi * freq * (t - start))
    ts, fs = sc.times, sc.forces
    if t <= ts[0]:
        return float(fs[0])
    if t >= ts[-1]:
        return float(fs[-1])
    i = bisect.bisect_right(ts, t) - 1
    t0, t1, f0, f1 = ts[i], ts[i + 1], fs[i], fs[i + 1]
    x = (t - t0) / (t1 - t0)
    if sc.kind == "trace":
        return float(f0 + x * (f1 - f0))
    return float(f0 + (f1 - f0) * (0.5 - 0.5 * math.cos(math.pi * x)))


def scenarios_for_equivalence(tmp_path):
    from bbw_mj.params.scenarios import Scenario
    tt = np.linspace(0.0, 1.3, 263)
    ff = 300.0 * np.sin(7.0 * tt) ** 2 - 20.0
    csv = write(tmp_path, "time_s,force_N\n" + "".join(f"{float(a)!r},{float(b)!r}\n"
                                                      for a, b in zip(tt, ff)))
    return [*BUILTIN.values(), load_scenario(csv),
            Scenario("trace", 1.0, "trace", (0.0, 0.1, 0.5, 1.0), (0.0, 100.0, -20.0, 5.0)),
            Scenario("late", 1.0, "trace", (0.2, 0.3, 0.9), (5.0, 50.0, -3.0)),
            Scenario("steps", 2.0, "ramps", (0.0, 0.1, 0.1000001, 0.7, 1.9),
                     (5.0, 5.0, 200.0, -30.0, 40.5)),
            Scenario("one", 1.0, "ramps", (0.5,), (3.0,)),
            Scenario("sine2", 2.0, "sine", sine=(10.0, 5.0, 3.3, 0.2)),
            Scenario("sine-fast", 1.0, "sine", sine=(1.0, 2.0, 2e9, 0.0))]


def test_compiled_force_equals_the_python_formula_bit_for_bit(tmp_path):
    """force_at (and force() for ramps and sines) is the pre-compilation formula exactly,
    at breakpoints, one ulp either side of them and at the loop's sample instants."""
    for sc in scenarios_for_equivalence(tmp_path):
        ts = np.array(sc.times + ((sc.sine[3],) if sc.sine else ()), dtype=float)
        t = np.concatenate([np.linspace(-0.1, sc.duration + 0.1, 5001), ts,
                            np.nextafter(ts, np.inf), np.nextafter(ts, -np.inf),
                            np.arange(int(sc.duration * 1e4) + 1) * 1e-4 + 0.5e-4, [-0.0]])
        want = np.array([reference_force_at(sc, x) for x in t])
        got = np.array([sc.force_at(x) for x in t])
        assert got.view(np.uint64).tolist() == want.view(np.uint64).tolist(), sc.name
        assert all(type(sc.force_at(x)) is float for x in t[:20])
        assert [sc.force_at(k) for k in range(-1, 3)] == [reference_force_at(sc, k)
                                                           for k in range(-1, 3)]
        vec = sc.force(t)
        if sc.kind == "trace":
            np.testing.assert_array_equal(vec, np.interp(t, sc.times, sc.forces))
        else:
            assert vec.view(np.uint64).tolist() == want.view(np.uint64).tolist(), sc.name
        assert sc.force(t.reshape(-1, 1)).shape == (t.size, 1) and np.ndim(sc.force(0.3)) == 0


def test_scenario_params_layout():
    from bbw_mj.params import scenarios as S
    sc = BUILTIN["fast-apply"]
    p, n = sc.params, len(sc.times)
    assert p[S.KIND] == S.RAMPS and p[S.N_POINTS] == n and not p.flags.writeable
    assert tuple(p[S.TABLE:S.TABLE + n]) == sc.times
    assert tuple(p[S.TABLE + n:S.TABLE + 2 * n]) == sc.forces
    p = BUILTIN["sine"].params
    assert p[S.KIND] == S.SINE and p[S.N_POINTS] == 0 and p.size == S.TABLE
    assert tuple(p[S.SINE_MEAN:S.SINE_START + 1]) == BUILTIN["sine"].sine
    assert p[S.SINE_FADE] == 0.5
    assert S.scenario_force(p, 1.0) == BUILTIN["sine"].force_at(1.0)
    assert S.scenario_params("trace", (0.0, 1.0), (2.0, 4.0))[S.KIND] == S.TRACE
    with pytest.raises(ParameterError, match="times/forces"):
        S.Scenario("empty", 1.0, "ramps").force_at(0.5)
