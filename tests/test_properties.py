"""Property-based robustness: malformed and extreme inputs end in a clean error or a valid result.

Parameter files are data only: whatever they contain, loading either returns a
validated object or raises ParameterError naming the file — never another
exception, never code execution, never a hang.
"""

from __future__ import annotations

import subprocess
import sys

import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bbw_mj.errors import BbwError, ParameterError
from bbw_mj.feel.profile import feel_profile_to_toml_table, load_feel_profile
from bbw_mj.params.scenarios import load_scenario
from bbw_mj.params.testbed import load_testbed
from bbw_mj.params.toml import to_toml_table

SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])

toml_scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 20, 10 ** 20),
    st.booleans(), st.text(max_size=12), st.lists(st.floats(allow_nan=False), max_size=4))


def mutate(table: dict, data) -> dict:
    """Replace, delete or add one field somewhere in a nested table."""
    path = []
    node = table
    while isinstance(node, dict) and node:
        key = data.draw(st.sampled_from(sorted(node)))
        path.append(key)
        if not isinstance(node[key], dict) or data.draw(st.booleans()):
            break
        node = node[key]
    parent = table
    for key in path[:-1]:
        parent = parent[key]
    action = data.draw(st.sampled_from(["replace", "delete", "add"]))
    if action == "replace":
        parent[path[-1]] = data.draw(toml_scalars)
    elif action == "delete":
        del parent[path[-1]]
    else:
        parent[data.draw(st.text(min_size=1, max_size=8))] = data.draw(toml_scalars)
    return table


def dump(table, path):
    try:
        path.write_text(tomli_w.dumps(table))
    except (TypeError, ValueError):
        path.write_text("x = nan\n[broken\n")  # not representable: write malformed TOML instead


@SETTINGS
@given(data=st.data())
def test_mutated_testbed_files(tmp_path_factory, data):
    base = to_toml_table(load_testbed("reference"))
    path = tmp_path_factory.mktemp("tb") / "bed.toml"
    dump(mutate(base, data), path)
    try:
        tb = load_testbed(path)
    except ParameterError as err:
        assert str(path) in str(err)
    else:
        assert tb.cylinder.A1 > tb.cylinder.A2 > 0   # a valid testbed came out


@SETTINGS
@given(data=st.data())
def test_mutated_feel_profiles(tmp_path_factory, data):
    base = feel_profile_to_toml_table(load_feel_profile(data.draw(
        st.sampled_from(["conventional", "firm-short", "soft-long"]))))
    path = tmp_path_factory.mktemp("feel") / "feel.toml"
    dump(mutate(base, data), path)
    try:
        prof = load_feel_profile(path)
    except ParameterError as err:
        assert str(path) in str(err)
    else:
        assert prof.s_max > 0


@SETTINGS
@given(rows=st.lists(st.tuples(st.one_of(st.floats(), st.text(max_size=5)),
                               st.one_of(st.floats(), st.text(max_size=5))), max_size=12),
       header=st.sampled_from(["time_s,force_N", "time,force", "", "time_s;force_N"]))
def test_arbitrary_scenario_csv(tmp_path_factory, rows, header):
    path = tmp_path_factory.mktemp("csv") / "trace.csv"
    path.write_text(header + "\n" + "\n".join(f"{a},{b}" for a, b in rows) + "\n")
    try:
        sc = load_scenario(path)
    except ParameterError as err:
        assert str(path) in str(err)
    else:
        assert sc.duration > 0 and len(sc.times) >= 2


@settings(max_examples=25, deadline=None)
@given(args=st.lists(st.sampled_from([
    "run", "inspect", "export", "plot", "report", "summary", "model", "--duration", "-1",
    "0", "nan", "--scenario", "sine", "fast-apply", "--testbed", "reference", "/dev/null",
    "--csv", "--out", "--control-rate", "7", "--physics-step", "1e-3", "--feel",
    "--seed", "x", "--pot-bits", "99", "--from", "--setting", "realistic", "--help"]),
    max_size=6))
def test_command_lines_never_traceback(tmp_path_factory, args):
    """Any command line ends with exit 0, a usage error (2) or a one-line error (2)."""
    cwd = tmp_path_factory.mktemp("cli")
    # keep any run short: long runs are not what this property is about
    if args and args[0] == "run" and "--duration" not in args:
        args = [*args, "--duration", "0.002"]
    r = subprocess.run([sys.executable, "-m", "bbw_mj.cli", *args, "--out", str(cwd / "o")]
                       if args and args[0] in ("run",) else
                       [sys.executable, "-m", "bbw_mj.cli", *args],
                       cwd=cwd, capture_output=True, text=True, timeout=120)
    assert "Traceback" not in r.stderr, (args, r.stderr)
    assert r.returncode in (0, 2), (args, r.returncode, r.stderr)
    if r.returncode == 2 and "usage:" not in r.stderr:
        assert len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)


numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10 ** 7))


@settings(max_examples=30, deadline=None)
@given(flag=st.sampled_from(["--duration", "--control-rate", "--physics-step", "--seed",
                             "--pot-bits", "--pressure-noise", "--force-noise", "--spool-hz",
                             "--delay"]),
       value=numbers)
def test_run_numeric_flags(tmp_path_factory, flag, value):
    """Every numeric run option, any number: a clean error or a (short) valid run."""
    from bbw_mj.cli.main import main
    out = tmp_path_factory.mktemp("num")
    args = ["run", flag, repr(value) if isinstance(value, float) else str(value),
            "--no-plots", "--quiet", "--out", str(out)]
    if flag != "--duration":
        args += ["--duration", "0.001"]
    elif 0.002 < value <= 3600:
        args[2] = "0.002"   # a valid but long duration: keep the run short
    try:
        rc = main(args)
    except SystemExit as exit_:       # argparse: a usage error
        rc = exit_.code
    assert rc in (0, 2)


def test_bbw_errors_are_value_errors_for_parameters():
    assert issubclass(ParameterError, BbwError) and issubclass(ParameterError, ValueError)
