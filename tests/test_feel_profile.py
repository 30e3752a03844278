"""Pedal-feel profiles (eq. 1): built-in files, TOML round trip, validation errors."""

from __future__ import annotations

import copy
import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bbw_mj.errors import ParameterError
from bbw_mj.feel.profile import (
    FeelProfile,
    ParametricFeelSet,
    TableFeelSet,
    builtin_feel_profiles,
    feel_profile_from_toml_table,
    feel_profile_to_toml_table,
    load_feel_profile,
    models_dir,
    write_feel_profile_toml,
)

CONV_APPLY = dict(k0=500.0, F_e=6.27, s_e=0.027, d0=40.0, d2=200.0, s_n=0.1, Fc0=12.0, c_fc=0.05)
CONV_RELEASE = dict(k0=500.0, F_e=6.27, s_e=0.027, d0=30.0, d2=150.0, s_n=0.1, Fc0=0.0,
                    c_fc=0.08)


def conventional_table() -> dict:
    return {"name": "t", "description": "test", "s_max": 0.12,
            "apply": {"form": "parametric", **CONV_APPLY},
            "release": {"form": "parametric", **CONV_RELEASE}}


def table_set(**over) -> dict:
    base = {"form": "table",
            "travel_m": [0.0, 0.04, 0.08, 0.12],
            "spring_force_N": [0.0, 40.0, 150.0, 500.0],
            "damping_Ns_per_m": [30.0, 40.0, 60.0, 90.0],
            "coulomb_force_N": [5.0, 6.0, 10.0, 20.0]}
    base.update(over)
    return base


def table_profile(apply=None, release=None, s_max=0.12) -> dict:
    return {"name": "tab", "s_max": s_max,
            "apply": apply if apply is not None else table_set(),
            "release": release if release is not None else table_set(coulomb_force_N=[0.0, 1.0, 5.0, 15.0])}


def write(tmp_path: Path, table: dict, name: str = "p.toml") -> Path:
    path = tmp_path / name
    path.write_text(tomli_w.dumps(table), encoding="utf-8")
    return path


def expect_error(tmp_path: Path, table: dict, field: str, words: tuple[str, ...] = ()) -> ParameterError:
    path = write(tmp_path, table)
    with pytest.raises(ParameterError) as info:
        load_feel_profile(path)
    err = info.value
    assert err.field == field, str(err)
    assert err.file == str(path), str(err)
    msg = str(err)
    assert str(path) in msg and field in msg and "allowed" in msg
    for w in words:
        assert w in msg, msg
    return err


# --------------------------------------------------------------------------- built-ins


def test_builtin_profiles_exist_and_load():
    assert {"conventional", "firm-short", "soft-long"} <= set(builtin_feel_profiles())
    for name in ("conventional", "firm-short", "soft-long"):
        p = load_feel_profile(name)
        assert p.name == name and p.description
    assert any(isinstance(load_feel_profile(n).apply, TableFeelSet)
               for n in builtin_feel_profiles())


def test_conventional_reference_numbers():
    """reference-testbed.md: ≈30 N at 20 mm, 140 N at 72 mm, 530 N at 115 mm; 12–77 N hysteresis."""
    p = load_feel_profile("conventional")
    assert p.s_max == 0.12
    assert p.apply == ParametricFeelSet(**CONV_APPLY)
    assert p.release == ParametricFeelSet(**CONV_RELEASE)
    ga = p.apply_threshold(np.array([0.020, 0.072, 0.115]))
    np.testing.assert_allclose(ga, [30.0, 140.0, 530.0], rtol=0.02)
    s = np.linspace(0.0, 0.115, 500)
    h = p.apply_threshold(s) - p.release_threshold(s)
    assert h[0] == pytest.approx(12.0, abs=1e-12)
    assert h[-1] == pytest.approx(77.0, abs=1.0)
    assert np.all(np.diff(h) > 0) and h.min() >= 12.0 - 1e-12 and h.max() <= 78.0


def test_profile_characters():
    conv, firm, soft = (load_feel_profile(n) for n in ("conventional", "firm-short", "soft-long"))
    assert 0.060 <= firm.s_max <= 0.070
    assert 0.145 <= soft.s_max <= 0.155
    assert isinstance(soft.apply, TableFeelSet) and isinstance(soft.release, TableFeelSet)
    s = 0.02
    assert firm.apply_threshold(s) > 2 * conv.apply_threshold(s) > 2 * soft.apply_threshold(s)
    assert firm.apply.damping(0.0) > conv.apply.damping(0.0) > soft.apply.damping(0.0)
    # each reaches a full braking force of the order of 400–700 N at full travel
    for p in (conv, firm, soft):
        assert 380.0 <= p.apply_threshold(p.s_max) <= 700.0


def test_models_dir_env_override(tmp_path, monkeypatch):
    (tmp_path / "feels").mkdir()
    write(tmp_path / "feels", conventional_table(), "mine.toml")
    monkeypatch.setenv("BBW_MJ_MODELS", str(tmp_path))
    assert models_dir() == tmp_path
    assert builtin_feel_profiles() == ["mine"]
    assert load_feel_profile("mine").name == "t"
    monkeypatch.delenv("BBW_MJ_MODELS")
    assert models_dir() == Path(__file__).resolve().parents[1] / "models"


def test_unknown_builtin_name_lists_the_known_ones():
    with pytest.raises(ParameterError) as info:
        load_feel_profile("no-such-feel")
    assert "conventional" in str(info.value) and "unknown feel profile" in str(info.value)


# ---------------------------------------------------------------------------- round trip


@pytest.mark.parametrize("name", ["conventional", "firm-short", "soft-long"])
def test_toml_round_trip(name, tmp_path):
    p = load_feel_profile(name)
    table = feel_profile_to_toml_table(p)
    again = feel_profile_from_toml_table(tomllib.loads(tomli_w.dumps(table)))
    assert again == p
    path = write_feel_profile_toml(p, tmp_path / f"{name}.toml")
    assert load_feel_profile(path) == p
    s = np.linspace(0, p.s_max, 101)
    assert np.array_equal(load_feel_profile(path).release_threshold(s), p.release_threshold(s))


def test_python_construction_and_replace():
    p = load_feel_profile("conventional")
    q = dataclasses.replace(p, apply=dataclasses.replace(p.apply, Fc0=20.0))
    assert q.apply_threshold(0.0) == pytest.approx(20.0)
    t = TableFeelSet(travel_m=np.array([0.0, 0.12]), spring_force_N=[0, 100],
                     damping_Ns_per_m=[10, 10], coulomb_force_N=[1, 1])
    assert t.travel_m == (0.0, 0.12)           # arrays normalized to float tuples
    FeelProfile(name="x", s_max=0.12, apply=t, release=t)
    hash(p)


# ---------------------------------------------------------------------------- validation


def test_spring_force_not_increasing_table(tmp_path):
    t = table_profile(apply=table_set(spring_force_N=[0.0, 40.0, 30.0, 500.0]))
    expect_error(tmp_path, t, "apply.spring_force_N[2]", ("strictly increase",))


def test_spring_force_zero_parametric(tmp_path):
    t = conventional_table()
    t["apply"].update(k0=0.0, F_e=0.0)
    expect_error(tmp_path, t, "apply.k0", ("strictly increasing",))


def test_spring_force_overflow(tmp_path):
    t = conventional_table()
    t["apply"]["s_e"] = 1e-4               # exp(0.12 / 1e-4) overflows
    expect_error(tmp_path, t, "apply.s_e", ("overflows",))


def test_spring_force_negative_at_zero_table(tmp_path):
    t = table_profile(apply=table_set(spring_force_N=[-1.0, 40.0, 150.0, 500.0]))
    expect_error(tmp_path, t, "apply.spring_force_N[0]", (">= 0",))


def test_negative_damping(tmp_path):
    t = conventional_table()
    t["apply"]["d0"] = -5.0
    expect_error(tmp_path, t, "apply.d0", ("0 < x",))
    t = conventional_table()
    t["release"]["d2"] = -100.0            # d(s) = 30 − 100 (s/0.1)² < 0 beyond 55 mm
    err = expect_error(tmp_path, t, "release.d2", ("damping",))
    assert err.value < 0
    t = table_profile(release=table_set(damping_Ns_per_m=[30.0, 0.0, 60.0, 90.0],
                                        coulomb_force_N=[0.0, 1.0, 5.0, 15.0]))
    expect_error(tmp_path, t, "release.damping_Ns_per_m[1]", ("> 0",))


def test_negative_coulomb(tmp_path):
    t = table_profile(apply=table_set(coulomb_force_N=[-0.5, 6.0, 10.0, 20.0]))
    expect_error(tmp_path, t, "apply.coulomb_force_N[0]", (">= 0",))
    t = conventional_table()
    t["apply"]["c_fc"] = -0.1              # F_c = 12 − 0.1·f < 0 where f > 120 N
    expect_error(tmp_path, t, "apply.c_fc", ("Coulomb",))


def test_threshold_not_increasing(tmp_path):
    """G_a = f + F_c must increase (the solver's bracket relies on it)."""
    t = table_profile(apply=table_set(spring_force_N=[0.0, 10.0, 20.0, 30.0],
                                      coulomb_force_N=[40.0, 5.0, 5.0, 5.0]),
                      release=table_set(spring_force_N=[0.0, 10.0, 20.0, 30.0],
                                        coulomb_force_N=[0.0, 0.0, 0.0, 0.0]))
    expect_error(tmp_path, t, "apply.coulomb_force_N", ("threshold",))


def test_release_threshold_above_apply(tmp_path):
    t = conventional_table()
    t["release"]["F_e"] = 8.0             # release spring harder than apply: G_r > G_a at depth
    expect_error(tmp_path, t, "release", ("exceeds the apply threshold",))


def test_table_shape_errors(tmp_path):
    expect_error(tmp_path, table_profile(apply=table_set(damping_Ns_per_m=[30.0, 40.0, 60.0])),
                 "apply.damping_Ns_per_m", ("different lengths",))
    expect_error(tmp_path, table_profile(apply=table_set(travel_m=[0.0, 0.08, 0.08, 0.12])),
                 "apply.travel_m[2]", ("strictly increase",))
    one = dict(travel_m=[0.0], spring_force_N=[0.0], damping_Ns_per_m=[1.0], coulomb_force_N=[0.0])
    expect_error(tmp_path, table_profile(apply=table_set(**one)), "apply.travel_m",
                 ("at least 2",))
    expect_error(tmp_path, table_profile(apply=table_set(travel_m=[0.0, 0.04, 0.08, 0.11])),
                 "apply.travel_m", ("cover [0, s_max]",))
    expect_error(tmp_path, table_profile(apply=table_set(travel_m=[0.001, 0.04, 0.08, 0.12])),
                 "apply.travel_m[0]", ("start at travel 0",))
    expect_error(tmp_path, table_profile(apply=table_set(travel_m=[0.0, 0.04, "x", 0.12])),
                 "apply.travel_m[2]", ("wrong type",))


def test_missing_unknown_and_wrongly_typed_fields(tmp_path):
    t = conventional_table()
    del t["apply"]["d0"]
    expect_error(tmp_path, t, "apply.d0", ("missing field",))
    t = conventional_table()
    del t["release"]
    expect_error(tmp_path, t, "release", ("missing field",))
    t = conventional_table()
    del t["s_max"]
    expect_error(tmp_path, t, "s_max", ("missing field",))
    t = conventional_table()
    t["apply"]["k1"] = 3.0
    expect_error(tmp_path, t, "apply.k1", ("unknown field",))
    t = conventional_table()
    t["colour"] = "red"
    expect_error(tmp_path, t, "colour", ("unknown field",))
    t = conventional_table()
    t["s_max"] = "0.12"
    expect_error(tmp_path, t, "s_max", ("wrong type",))
    t = conventional_table()
    t["apply"]["k0"] = True
    expect_error(tmp_path, t, "apply.k0", ("wrong type",))
    t = conventional_table()
    t["apply"] = 5
    expect_error(tmp_path, t, "apply", ("wrong type",))
    t = table_profile(apply=table_set(travel_m="0, 0.12"))
    expect_error(tmp_path, t, "apply.travel_m", ("wrong type",))
    t = conventional_table()
    t["s_max"] = 0.0
    expect_error(tmp_path, t, "s_max", ("0 < x",))


def test_form_errors(tmp_path):
    t = conventional_table()
    t["apply"]["form"] = "spline"
    expect_error(tmp_path, t, "apply.form", ("unknown form", "parametric", "table"))
    t = conventional_table()
    del t["release"]["form"]
    expect_error(tmp_path, t, "release.form", ("missing field",))
    t = conventional_table()           # parametric keys under form = "table"
    t["apply"]["form"] = "table"
    expect_error(tmp_path, t, "apply.F_e", ("unknown field",))


def test_malformed_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('name = "x"\ns_max = 0.1 0.2\n', encoding="utf-8")
    with pytest.raises(ParameterError) as info:
        load_feel_profile(path)
    assert info.value.file == str(path) and "malformed TOML" in str(info.value)
    with pytest.raises(ParameterError) as info:
        load_feel_profile(tmp_path / "missing.toml")
    assert "file not found" in str(info.value)


# ---------------------------------------------------------------------- property tests

_number = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10),
                    st.text(max_size=3), st.booleans(), st.lists(st.floats(), max_size=3))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(which=st.sampled_from(["apply", "release", None]), key=st.sampled_from(
    ["k0", "F_e", "s_e", "d0", "d2", "s_n", "Fc0", "c_fc", "form", "s_max", "name", "extra"]),
    value=_number)
def test_mutated_tables_give_profile_or_parameter_error(which, key, value):
    """Any single-field corruption either still validates or raises ParameterError, never else."""
    t = copy.deepcopy(conventional_table())
    (t if which is None else t[which])[key] = value
    try:
        p = feel_profile_from_toml_table(t, file="mut.toml")
    except ParameterError as err:
        assert err.file == "mut.toml"
        return
    s = p.validation_grid()
    assert np.all(p.release_threshold(s) <= p.apply_threshold(s) + 1e-9)


@settings(max_examples=60, deadline=None)
@given(k0=st.floats(0.0, 5000.0), fe=st.floats(0.1, 50.0), se=st.floats(0.01, 0.1),
       fc0=st.floats(0.0, 30.0), c=st.floats(0.0, 0.5), cr=st.floats(0.0, 0.5))
def test_valid_parametric_profiles_have_ordered_increasing_thresholds(k0, fe, se, fc0, c, cr):
    a = ParametricFeelSet(k0=k0, F_e=fe, s_e=se, d0=10.0, d2=5.0, s_n=0.1, Fc0=fc0, c_fc=c)
    r = dataclasses.replace(a, Fc0=0.0, c_fc=cr)
    p = FeelProfile(name="h", s_max=0.1, apply=a, release=r)
    s = p.validation_grid()
    ga, gr = p.apply_threshold(s), p.release_threshold(s)
    assert np.all(np.diff(ga) > 0) and np.all(np.diff(gr) > 0) and np.all(gr <= ga + 1e-9)
