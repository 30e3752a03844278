"""Parameter files: the reference loads; each kind of bad file has its own clear error."""

from __future__ import annotations

import math
import re

import pytest

from bbw_mj.errors import ParameterError
from bbw_mj.params import testbed as params
from bbw_mj.params.testbed import load_testbed
from bbw_mj.params.toml import read_toml, to_toml_table


def write(tmp_path, text, name="bed.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_reference_values(reference_testbed):
    tb = reference_testbed
    assert tb.geometry.r1 == 0.07 and tb.geometry.r2 == 0.28
    assert math.isclose(math.degrees(tb.geometry.alpha), 15.0, rel_tol=1e-12)
    assert math.isclose(tb.cylinder.A1, 4.909e-4, rel_tol=2e-4)
    assert math.isclose(tb.cylinder.A2, 3.369e-4, rel_tol=2e-4)


def test_round_trip(reference_testbed):
    table = to_toml_table(reference_testbed)
    assert params.testbed_from_table(table) == reference_testbed


def expect_error(path, field_pattern, reason_pattern):
    with pytest.raises(ParameterError) as info:
        load_testbed(path)
    err = info.value
    msg = str(err)
    assert str(path) in msg, msg
    assert re.search(field_pattern, err.field), (err.field, msg)
    assert re.search(reason_pattern, msg), msg
    assert "allowed" in msg
    return err


def test_missing_field(tmp_path, reference_toml_text):
    p = write(tmp_path, reference_toml_text.replace("r1 = 0.07", "# r1 removed"))
    expect_error(p, r"^geometry\.r1$", "missing field")


def test_missing_table(tmp_path, reference_toml_text):
    text = reference_toml_text.split("[cylinder]")[0]
    expect_error(write(tmp_path, text), r"^cylinder$", "missing field")


def test_unknown_field(tmp_path, reference_toml_text):
    p = write(tmp_path, reference_toml_text.replace("r1 = 0.07", "r1 = 0.07\nr3 = 0.1"))
    err = expect_error(p, r"^geometry\.r3$", "unknown field")
    assert "r1" in err.allowed  # lists the known fields


def test_wrong_type(tmp_path, reference_toml_text):
    p = write(tmp_path, reference_toml_text.replace("r2 = 0.28", 'r2 = "long"'))
    expect_error(p, r"^geometry\.r2$", "wrong type")
    p = write(tmp_path, reference_toml_text.replace("bore = 0.025", "bore = true"))
    expect_error(p, r"^cylinder\.bore$", "wrong type")


def test_out_of_range(tmp_path, reference_toml_text):
    p = write(tmp_path, reference_toml_text.replace("m_piston = 0.35", "m_piston = -0.35"))
    err = expect_error(p, r"^inertia\.m_piston$", "-0.35")
    assert "0 < x" in err.allowed and "kg" in err.allowed
    p = write(tmp_path, reference_toml_text.replace("bore = 0.025", "bore = 0.0"))
    expect_error(p, r"^cylinder\.bore$", r"0\.0")
    p = write(tmp_path, reference_toml_text.replace("rod = 0.014", "rod = 0.03"))
    expect_error(p, r"^cylinder\.rod$", "annulus")
    p = write(tmp_path, reference_toml_text.replace("r1 = 0.07", "r1 = nan"))
    expect_error(p, r"^geometry\.r1$", "nan")


def test_impossible_geometry_stroke(tmp_path, reference_toml_text):
    # A short stroke: the piston leaves [0, L] before full travel.
    p = write(tmp_path, reference_toml_text.replace("stroke = 0.055", "stroke = 0.050")
              .replace("s_k0 = 0.048", "s_k0 = 0.020"))
    expect_error(p, r"^geometry$", "cannot reach the cylinder within the stroke")


def test_impossible_geometry_dead_point(tmp_path, reference_toml_text):
    # Cylinder pointing at the hinge (alpha = -arctan) passes a dead point:
    # with the mount straight below the rod eye, ds_k/dφ = 0 at rest.
    text = reference_toml_text.replace("alpha = 0.2617993877991494", f"alpha = {math.pi / 2}")
    expect_error(write(tmp_path, text), r"^geometry$", "dead point")


def test_dead_point_within_travel(tmp_path, reference_toml_text):
    # alpha = 1.2 rad: J < 0 at rest but it changes sign before full travel.
    text = reference_toml_text.replace("alpha = 0.2617993877991494", "alpha = 1.2")
    err = expect_error(write(tmp_path, text), r"^geometry$", "dead point")
    assert "travel" in str(err.value)


def test_malformed_toml(tmp_path, reference_toml_text):
    p = write(tmp_path, reference_toml_text.replace("[inertia]", "[inertia"))
    expect_error(p, r"<file>", "malformed TOML")


def test_missing_file(tmp_path):
    p = tmp_path / "nope.toml"
    expect_error(p, r"<file>", "not found")


def test_unknown_builtin_name():
    with pytest.raises(ParameterError, match="unknown testbed.*reference"):
        load_testbed("no-such-bed")


def test_replace_dotted(reference_testbed):
    tb = reference_testbed.replace(**{"geometry.r1": 0.075})
    assert tb.geometry.r1 == 0.075 and tb.geometry.r2 == reference_testbed.geometry.r2
    with pytest.raises(ParameterError, match="unknown field"):
        reference_testbed.replace(**{"geometry.r9": 1.0})
    with pytest.raises(ParameterError, match="r1") as info:
        reference_testbed.replace(**{"geometry.r1": 0.5})  # r1 >= r2
    assert info.value.field == "geometry.r1"


def test_cylinder_must_fit_its_stroke(reference_testbed):
    with pytest.raises(ParameterError, match="closed .* must exceed the stroke"):
        reference_testbed.replace(**{"geometry.l_c0": 0.1, "geometry.s_k0": 0.048})


def test_read_toml_is_data_only(tmp_path):
    # A parameter file is parsed, never executed: python in it is just a string.
    p = write(tmp_path, 'name = "__import__(\'os\').system(\'false\')"\n')
    assert read_toml(p)["name"].startswith("__import__")
    with pytest.raises(ParameterError):
        load_testbed(p)


def test_dataclasses_are_frozen(reference_testbed):
    import dataclasses
    with pytest.raises(dataclasses.FrozenInstanceError):
        reference_testbed.geometry.r1 = 1.0  # type: ignore[misc]
    assert isinstance(reference_testbed, params.Testbed)


def test_hydraulic_fields_validated(tmp_path, reference_toml_text):
    p = write(tmp_path, reference_toml_text.replace("rated_flow = 1.6666666666666666e-4",
                                                    "rated_flow = -1e-4"))
    err = expect_error(p, r"^valve\.rated_flow$", "-0.0001")
    assert "m³/s" in err.allowed
    p = write(tmp_path, reference_toml_text.replace("underlap = 0.0", "underlap = 0.5"))
    expect_error(p, r"^valve\.underlap$", "0.5")
    p = write(tmp_path, reference_toml_text.replace("spool_dynamics = false", "spool_dynamics = 1"))
    expect_error(p, r"^valve\.spool_dynamics$", "wrong type")
    p = write(tmp_path, reference_toml_text.replace("coulomb = 40.0", "coulomb = 40.0\nstiction = 50.0"))
    expect_error(p, r"^friction\.stiction$", "unknown field")
