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
