"""Fitting a table-form feel profile to a measured force/travel CSV (bbw_mj.feel.fit)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bbw_mj.errors import ParameterError
from bbw_mj.feel.fit import (
    CSV_COLUMNS,
    MIN_ROWS,
    fit_feel_profile,
    read_feel_csv,
    write_feel_profile_toml,
)
from bbw_mj.feel.profile import TableFeelSet, load_feel_profile
from bbw_mj.feel.solver import simulate_feel
from bbw_mj.plots.feel import plot_feel_curves

SIM_DT = 1e-4          # s, PedalFeel step generating the data
SAMPLE_EVERY = 10      # -> 1 kHz CSV
FORCE_NOISE_N = 0.5
TRAVEL_NOISE_M = 10e-6


def force_history(dt: float) -> np.ndarray:
    """Slow (16 s) apply/release to 480 N, fast stabs (0.15 s) to 150/300/480 N, medium cycles."""
    segs = [(0.5, 0.0), (16.0, 480.0), (1.0, 480.0), (16.0, 0.0), (1.0, 0.0)]
    for peak in (150.0, 300.0, 480.0):
        segs += [(0.15, peak), (0.4, peak), (0.15, 0.0), (0.6, 0.0)]
    segs += [(1.0, 400.0), (0.3, 400.0), (1.0, 0.0), (0.8, 0.0)]
    segs += [(0.3, 250.0), (0.3, 250.0), (2.0, 0.0), (0.8, 0.0)]
    t = np.arange(0.0, sum(d for d, _ in segs), dt)
    F = np.zeros_like(t)
    t0, f0 = 0.0, 0.0
    for d, f1 in segs:
        m = (t >= t0) & (t < t0 + d + 1e-12)
        x = (t[m] - t0) / d
        F[m] = f0 + (f1 - f0) * 0.5 * (1 - np.cos(np.pi * x))
        t0, f0 = t0 + d, f1
    return F


def write_measurement(path: Path, profile_name: str = "conventional", seed: int = 1) -> None:
    p = load_feel_profile(profile_name)
    F = force_history(SIM_DT)
    s, _, _ = simulate_feel(p, F, SIM_DT)
    idx = np.arange(SAMPLE_EVERY - 1, F.size, SAMPLE_EVERY)
    rng = np.random.default_rng(seed)
    t = (idx + 1) * SIM_DT                  # s after step k belongs to the end of the step
    f = F[idx] + rng.normal(0.0, FORCE_NOISE_N, idx.size)
    x = s[idx] + rng.normal(0.0, TRAVEL_NOISE_M, idx.size)
    rows = "\n".join(f"{a:.6f},{b:.6f},{c:.9f}" for a, b, c in zip(t, f, x))
    path.write_text(f"# synthetic '{profile_name}' measurement, 1 kHz\n"
                    f"time_s,force_N,travel_m\n{rows}\n", encoding="utf-8")


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    path = tmp_path_factory.mktemp("fit") / "conventional.csv"
    write_measurement(path)
    return path, fit_feel_profile(path, name="conv-fit")


def visited_grid(result, n=400):
    lo, hi = result.travel_range_m
    return np.linspace(lo + 0.1 * (hi - lo), lo + 0.9 * (hi - lo), n)


def test_fit_recovers_thresholds_within_2_percent(fitted):
    """G_a, G_r within 2 % over 10–90 % of the visited travel (measured 0.12 % / 0.27 %)."""
    _, r = fitted
    true = load_feel_profile("conventional")
    s = visited_grid(r)
    assert r.travel_range_m[1] > 0.10
    for fit_g, true_g in ((r.profile.apply_threshold, true.apply_threshold),
                          (r.profile.release_threshold, true.release_threshold)):
        err = np.max(np.abs(fit_g(s) / true_g(s) - 1.0))
        assert err < 0.02, err
    # the hysteresis (the sum of the two Coulomb forces) too, within 1 N
    h_fit = r.profile.apply_threshold(s) - r.profile.release_threshold(s)
    h_true = true.apply_threshold(s) - true.release_threshold(s)
    assert np.max(np.abs(h_fit - h_true)) < 1.0


def test_fit_recovers_damping_within_5_percent(fitted):
    """d_a, d_r within 5 % over 10–90 % of the visited travel (measured 0.36 % / 1.2 %)."""
    _, r = fitted
    true = load_feel_profile("conventional")
    s = visited_grid(r)
    for fit_d, true_d in ((r.profile.apply.damping, true.apply.damping),
                          (r.profile.release.damping, true.release.damping)):
        err = np.max(np.abs(fit_d(s) / true_d(s) - 1.0))
        assert err < 0.05, err


def test_fit_residuals_are_the_noise(fitted):
    _, r = fitted
    assert r.success
    for rms, mx in ((r.apply_rms_N, r.apply_max_N), (r.release_rms_N, r.release_max_N)):
        assert 0.9 * FORCE_NOISE_N < rms < 1.2 * FORCE_NOISE_N
        assert mx < 6 * FORCE_NOISE_N
    assert r.n_apply > 1000 and r.n_release > 1000 and r.n_stick > 1000
    text = r.report()
    assert "apply" in text and "release" in text and "RMS" in text
    assert isinstance(r.profile.apply, TableFeelSet) and r.profile.name == "conv-fit"
    assert r.profile.s_max == pytest.approx(r.travel_range_m[1])


def test_fitted_profile_round_trips_through_toml(fitted, tmp_path):
    csv, r = fitted
    path = write_feel_profile_toml(r.profile, tmp_path / "fitted.toml")
    again = load_feel_profile(path)
    assert again == r.profile
    s = np.linspace(0.0, again.s_max, 301)
    assert np.array_equal(again.apply_threshold(s), r.profile.apply_threshold(s))
    assert np.array_equal(again.release.damping(s), r.profile.release.damping(s))
    png = plot_feel_curves(again, tmp_path / "fit.png", measured=read_feel_csv(csv))
    assert png.stat().st_size > 20_000


def test_fit_with_explicit_knots(fitted):
    csv, r = fitted
    knots = [0.0, 0.01, 0.02, 0.035, 0.05, 0.065, 0.08, 0.09, 0.1, 0.112]
    r2 = fit_feel_profile(csv, knots=knots, s_max=0.112)
    assert r2.knots_m == tuple(knots) and r2.profile.s_max == 0.112
    true = load_feel_profile("conventional")
    s = visited_grid(r2)
    assert np.max(np.abs(r2.profile.apply_threshold(s) / true.apply_threshold(s) - 1)) < 0.02
    with pytest.raises(ParameterError) as info:
        fit_feel_profile(csv, knots=[0.0, 0.05, 0.04, 0.2])
    assert info.value.field == "knots"


# ----------------------------------------------------------------------- CSV validation


def csv_text(rows: int = MIN_ROWS + 10, header: str = "time_s,force_N,travel_m") -> list[str]:
    t = np.arange(rows) * 1e-3
    return [header] + [f"{a:.4f},{10 + 5 * np.sin(a):.4f},{0.01 + 0.001 * a:.6f}" for a in t]


def write_lines(tmp_path: Path, lines: list[str]) -> Path:
    path = tmp_path / "m.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def expect_csv_error(tmp_path, lines, field_part, words=()):
    path = write_lines(tmp_path, lines)
    with pytest.raises(ParameterError) as info:
        read_feel_csv(path)
    err = info.value
    assert err.file == str(path) and str(path) in str(err)
    assert field_part in err.field, str(err)
    for w in words:
        assert w in str(err), str(err)
    return err


def test_csv_accepts_comment_and_any_column_order(tmp_path):
    lines = ["# rig 3, 2024-05-01", "# second comment"] + csv_text()
    m = read_feel_csv(write_lines(tmp_path, lines))
    assert m.time_s.size == MIN_ROWS + 10 and m.dt_s == pytest.approx(1e-3)
    lines = csv_text(header="travel_m,time_s,force_N")
    lines = [lines[0]] + [",".join([r.split(",")[2], r.split(",")[0], r.split(",")[1]])
                          for r in lines[1:]]
    m2 = read_feel_csv(write_lines(tmp_path, lines))
    np.testing.assert_allclose(m2.travel_m, m.travel_m)
    assert CSV_COLUMNS == ("time_s", "force_N", "travel_m")


def test_csv_header_errors(tmp_path):
    expect_csv_error(tmp_path, csv_text(header="time_s,force_N"), "line 1", ("missing",))
    expect_csv_error(tmp_path, csv_text(header="time_s,force_N,travel_mm"), "line 1",
                     ("travel_mm",))
    expect_csv_error(tmp_path, csv_text(header="time_s,force_N,travel_m,extra"), "line 1",
                     ("unexpected",))
    expect_csv_error(tmp_path, ["# only a comment"], "<header>", ("no header",))


def test_csv_value_errors_name_line_and_column(tmp_path):
    lines = csv_text()
    lines[5] = "0.0040,abc,0.01"
    err = expect_csv_error(tmp_path, lines, "line 6, column force_N", ("not a number",))
    assert err.value == "abc"
    lines = csv_text()
    lines[7] = "0.0060,12.0,nan"
    expect_csv_error(tmp_path, lines, "line 8, column travel_m", ("not finite",))
    lines = csv_text()
    lines[9] = "0.0080,12.0"
    expect_csv_error(tmp_path, lines, "line 10, column <row>", ("2 fields",))
    lines = csv_text()
    lines[20] = "0.0010,12.0,0.01"                    # time going backwards
    expect_csv_error(tmp_path, lines, "line 21, column time_s", ("strictly increase",))
    lines = csv_text()
    lines[30] = "0.0290,12.0,25.0"                    # travel in mm, not m
    expect_csv_error(tmp_path, lines, "line 31, column travel_m", ("sane range",))
    lines = csv_text()
    lines[30] = "0.0290,1e6,0.01"
    expect_csv_error(tmp_path, lines, "line 31, column force_N", ("sane range",))
    lines = csv_text(rows=400)
    del lines[40:60]                                   # a 21 ms gap in 1 ms sampling
    expect_csv_error(tmp_path, lines, "line 41, column time_s", ("sampling gap",))
    expect_csv_error(tmp_path, csv_text(rows=50), "<rows>", ("too few rows",))
    with pytest.raises(ParameterError) as info:
        read_feel_csv(tmp_path / "absent.csv")
    assert "file not found" in str(info.value)


def test_fit_rejects_data_without_motion(tmp_path):
    path = write_lines(tmp_path, csv_text(rows=2000))
    with pytest.raises(ParameterError) as info:
        fit_feel_profile(path)
    assert "applying and releasing" in str(info.value)
