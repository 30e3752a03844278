"""Controllers as plug-ins of every command: file, module and entry-point specs, the
registry's register_controller, the log's record of a user's controller, its rerun,
its errors, and compare / sweep with a user's controller beside a built-in."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bbw_mj.controllers import registry
from bbw_mj.controllers.registry import (
    ControllerSpecError,
    controller_entry,
    make_controller,
    register_controller,
    unregister_controller,
)
from bbw_mj.errors import ParameterError
from bbw_mj.logs.mcap import read_log

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "compiled_controller.py"

#: A Python controller of the protocol (not compiled): holds the valve at ``command``.
HOLD_SOURCE = '''
from bbw_mj.signals import Command


class HoldValve:
    """Holds the valve at a fixed command."""

    name = "hold"

    def __init__(self, model, period, command=0.0):
        self.model, self.period = model, period
        self.config = {"command": float(command)}

    def reset(self, meas, ref):
        pass

    def update(self, meas, ref):
        u = self.config["command"]
        return Command(u, u, {"held": u})
'''


def cli(*args, cwd, env=None):
    return subprocess.run([sys.executable, "-m", "bbw_mj.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600, env=env)


def params_of(log_path) -> dict:
    return tomllib.loads(read_log(log_path).params_toml)


@pytest.fixture
def user_file(tmp_path) -> Path:
    """A copy of the worked example (a compiled controller) in the test's folder."""
    path = tmp_path / "mine.py"
    shutil.copy(EXAMPLE, path)
    return path


def test_file_controller_through_the_cli_logged_reported_and_rerun(tmp_path, user_file):
    """`bbw-mj run --controller mine.py:PositionPD` in a subprocess: the log names the
    controller (spec, file, sha256, class, name) and holds its parameters, the piston
    follows the reference, `report` shows it, and `run --from` repeats it bit for bit,
    warns when the file changed and refuses when it is gone."""
    r = cli("run", "--controller", "mine.py:PositionPD", "--controller-option", "kd=0.5",
            "--duration", "0.3", "--no-plots", "--scene-rate", "0", "--out", "r1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "mine.py:PositionPD" in r.stdout
    log = tmp_path / "r1" / "run.mcap"
    params = params_of(log)
    ctl = params["controller"]
    assert params["run"]["controller"] == f"{user_file.resolve()}:PositionPD"
    assert ctl["source"] == "file" and ctl["spec"] == "mine.py:PositionPD"
    assert ctl["file"] == str(user_file.resolve())
    assert ctl["sha256"] == registry.file_sha256(user_file)
    assert ctl["class"] == "PositionPD" and ctl["name"] == "position-pd"
    assert params["controller_config"] == {"kd": 0.5}            # the options given
    p = ctl["parameters"]                                         # the resolved gains
    assert p["kd"] == 0.5 and p["kp"] > 0 and p["kff_extend"] > 0
    assert ctl["params"][:3] == [1e-4, p["kp"], 0.5]              # the compiled params
    data = read_log(log)
    ch = data.channels()
    ref = ch["piston_position_ref"]
    assert np.ptp(ref) > 5e-3                                      # the reference moved 5 mm+
    assert np.max(np.abs(ch["piston_position"] - ref)) < 0.1 * np.ptp(ref)   # and was tracked
    assert {"s_hat", "p_term", "d_term"} <= set(data.controller_terms)

    r = cli("report", str(log), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    page = (tmp_path / "r1" / "report.html").read_text()
    assert 'id="controller"' in page and ctl["sha256"] in page and "parameter kd" in page

    r = cli("run", "--from", str(log), "--no-plots", "--scene-rate", "0", "--out", "r2",
            cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "warning" not in r.stderr
    again = read_log(tmp_path / "r2" / "run.mcap").channels()
    for k in ("piston_position", "valve_command", "p1"):
        np.testing.assert_array_equal(again[k], ch[k])

    user_file.write_text(user_file.read_text() + "\n# edited\n")
    r = cli("run", "--from", str(log), "--duration", "0.01", "--no-plots", "--scene-rate", "0",
            "--out", "r3", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "changed since" in r.stderr and str(user_file.resolve()) in r.stderr

    user_file.unlink()
    r = cli("run", "--from", str(log), "--no-plots", "--out", "r4", cwd=tmp_path)
    assert r.returncode == 2
    line, = r.stderr.strip().splitlines()
    assert "missing" in line and str(user_file.resolve()) in line


def test_module_spec_runs_and_is_logged(tmp_path, monkeypatch):
    """``pkg.module:Class`` of an importable package, through RunSpec and execute."""
    pkg = tmp_path / "userpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "laws.py").write_text(EXAMPLE.read_text())
    monkeypatch.syspath_prepend(str(tmp_path))
    from bbw_mj import load_feel_profile, load_scenario, load_testbed
    from bbw_mj.runs.execute import execute
    from bbw_mj.runs.spec import RunSpec, spec_from_log
    spec = RunSpec.for_setting(load_testbed("reference"), load_feel_profile("conventional"),
                               load_scenario("fast-apply"), controller="userpkg.laws:PositionPD",
                               controller_options={"kd": 0.25}, duration=0.05)
    out = execute(spec, tmp_path / "run", plots=False, scene_rate=0)
    assert out.status == "ok"
    params = params_of(out.log)
    assert params["run"]["controller"] == "userpkg.laws:PositionPD"
    ctl = params["controller"]
    assert ctl["source"] == "module" and ctl["target"] == "userpkg.laws:PositionPD"
    assert ctl["file"] == str((pkg / "laws.py").resolve()) and len(ctl["sha256"]) == 64
    assert ctl["class"] == "userpkg.laws.PositionPD" and ctl["parameters"]["kd"] == 0.25
    back = spec_from_log(out.log)
    assert back.controller == "userpkg.laws:PositionPD" and back.controller_config == {"kd": 0.25}


def _plugin_folder(tmp_path) -> Path:
    """A folder that importlib.metadata reads as an installed distribution with two
    entry points of the group: a working Python controller and a broken one."""
    site = tmp_path / "site"
    (site / "bbwplug").mkdir(parents=True)
    (site / "bbwplug" / "__init__.py").write_text(HOLD_SOURCE)
    info = site / "bbwplug-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: bbwplug\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[bbw_mj.controllers]\nhold = bbwplug:HoldValve\nbroken = bbwplug.nothere:Missing\n"
        "twin = bbwplug:HoldValve\npid = bbwplug:HoldValve\n")
    other = site / "otherplug-2.0.dist-info"           # a second distribution: a name clash
    other.mkdir()
    (other / "METADATA").write_text("Metadata-Version: 2.1\nName: otherplug\nVersion: 2.0\n")
    (other / "entry_points.txt").write_text("[bbw_mj.controllers]\ntwin = bbwplug:HoldValve\n")
    return site


def test_entry_point_plugin_found_and_a_broken_one_named(tmp_path):
    site = _plugin_folder(tmp_path)
    import os
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(site), *filter(None, [os.environ.get("PYTHONPATH")])])}
    r = cli("run", "--controller", "hold", "--controller-option", "command=0.02",
            "--duration", "0.05", "--no-plots", "--scene-rate", "0", "--out", "r", cwd=tmp_path,
            env=env)
    assert r.returncode == 0, r.stderr
    params = params_of(tmp_path / "r" / "run.mcap")
    ctl = params["controller"]
    assert params["run"]["controller"] == "hold"
    assert ctl["source"] == "plugin" and ctl["distribution"] == "bbwplug 0.1"
    assert ctl["entry_point"] == "bbw_mj.controllers:hold" and ctl["target"] == "bbwplug:HoldValve"
    assert ctl["parameters"] == {"command": 0.02}
    u = read_log(tmp_path / "r" / "run.mcap").channels()["valve_command"]
    assert np.all(u == 0.02)                          # the plug-in's command was applied

    r = cli("run", "--controller", "broken", "--duration", "0.01", "--no-plots", "--out", "b",
            cwd=tmp_path, env=env)
    assert r.returncode == 2
    line, = r.stderr.strip().splitlines()
    assert "'broken'" in line and "broken = bbwplug.nothere:Missing" in line
    assert "bbwplug 0.1" in line and "ModuleNotFoundError" in line

    r = cli("run", "--controller", "twin", "--duration", "0.01", "--no-plots", "--out", "t",
            cwd=tmp_path, env=env)
    assert r.returncode == 2
    line, = r.stderr.strip().splitlines()
    assert "two installed plug-ins have this name" in line
    assert "bbwplug 0.1" in line and "otherplug 2.0" in line

    r = cli("controllers", cwd=tmp_path, env=env)        # other commands still work
    assert r.returncode == 0, r.stderr
    assert "hold" in r.stdout and "Holds the valve" in r.stdout and "broken" in r.stdout
    assert "not used: the built-in controller of that name comes first" in r.stdout


def _error(spec, *, build=False, **options) -> str:
    with pytest.raises(ControllerSpecError) as info:
        entry = controller_entry(spec)
        if build:
            from bbw_mj import load_testbed
            entry.build(load_testbed("reference"), 1e-4, **options)
    message = str(info.value)
    assert "\n" not in message and repr(spec) in message and "allowed:" in message
    return message


def test_bad_specs_are_one_line_naming_spec_reason_and_expected(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes.txt").write_text("")
    (tmp_path / "laws.py").write_text(HOLD_SOURCE + "\nclass NotOne:\n    pass\n\n"
                                      "def gives_nothing(model, period):\n    return object()\n")
    (tmp_path / "broken.py").write_text("import nowhere_to_be_found\n")
    assert "no file" in _error("absent.py:PositionPD")
    assert "not a Python file" in _error("notes.txt:X")
    m = _error("laws.py:Nope")
    assert "has no 'Nope'" in m and "HoldValve" in m              # the classes it has
    assert "not a controller" in _error("laws.py:NotOne")
    m = _error("laws.py:HoldValve", build=True, gain=3.0)
    assert "does not fit" in m and "gain" in m and "model_testbed, period" in m
    assert "without name, period, model, config, reset, update" in _error(
        "laws.py:gives_nothing", build=True)
    assert "importing" in _error("broken.py:X") and "nowhere_to_be_found" in _error("broken.py:X")
    assert "ModuleNotFoundError" in _error("no_such_pkg.mod:Class")
    assert "unknown controller" in _error("no-such-controller")
    with pytest.raises(ParameterError, match="--controller-option.bogus"):
        registry.check_options("pid", {"bogus": 1.0})
    with pytest.raises(ParameterError, match="--controller-option.gain_margin_db"):
        registry.check_options("pid", {"gain_margin_db": "high"})
    typed = registry.check_options("pid", {"gain_margin_db": 10})   # as the config holds it
    assert typed == {"gain_margin_db": 10.0} and type(typed["gain_margin_db"]) is float
    from bbw_mj.cli.main import main
    import io
    from contextlib import redirect_stderr
    err = io.StringIO()
    with redirect_stderr(err):
        assert main(["run", "--controller", "open-loop", "--duration", "0.01",
                     "--out", str(tmp_path / "o")]) == 2
    line, = err.getvalue().strip().splitlines()
    assert "not a closed-loop controller" in line


def test_register_controller_function_decorator_and_clashes(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "laws.py").write_text(HOLD_SOURCE)
    hold = controller_entry("laws.py:HoldValve").build.factory
    try:
        register_controller("my-hold", hold, summary="held valve")
        e = controller_entry("my-hold")
        assert e.source == "registered" and e.summary == "held valve"
        assert e.identity["target"].endswith(":HoldValve")
        with pytest.raises(ControllerSpecError, match="already registered"):
            register_controller("my-hold", hold)
        with pytest.raises(ControllerSpecError, match="already registered"):
            register_controller("pid", hold)                      # a built-in's name
        register_controller("my-hold", hold, replace=True)

        @register_controller
        class Decorated(hold):
            name = "decorated-hold"
        assert controller_entry("decorated-hold").build.factory is Decorated
        with pytest.raises(ControllerSpecError, match="not a controller name"):
            register_controller("a:b", hold)
        ctl = make_controller("decorated-hold", None, 1e-4, command=0.1)
        assert ctl.config == {"command": 0.1}
    finally:
        for name in ("my-hold", "decorated-hold"):
            registry.REGISTRY.pop(name, None)
    with pytest.raises(ControllerSpecError, match="not registered"):
        unregister_controller("my-hold")


def test_compare_a_user_controller_beside_a_builtin(tmp_path, user_file):
    from bbw_mj import load_feel_profile, load_scenario, load_testbed
    from bbw_mj.studies.compare import compare_testbeds
    result = compare_testbeds([load_testbed("reference")], [load_scenario("fast-apply")],
                              load_feel_profile("conventional"), tmp_path / "cmp",
                              controller=[f"{user_file}:PositionPD", "pid"],
                              controller_options=[{"kd": 0.1}, {}], duration=0.2)
    assert result.labels == ["PositionPD", "pid"]
    assert [r.status for r in result.runs] == ["ok", "ok"], [r.reason for r in result.runs]
    peak = {r.label: r.metrics["peak_piston_error_m"] for r in result.runs}
    assert 0 < peak["PositionPD"] < 5e-3 and 0 < peak["pid"] < 5e-3
    assert peak["PositionPD"] != peak["pid"]
    assert "| PositionPD | pid |" in result.markdown
    with pytest.raises(ParameterError, match="two or more"):
        compare_testbeds([load_testbed("reference")], [load_scenario("fast-apply")],
                         load_feel_profile("conventional"), tmp_path / "one", controller="pid")


def test_compare_cli_options_follow_their_controller(tmp_path):
    import argparse

    from bbw_mj.cli.common import add_controller_args, controllers_and_options
    p = argparse.ArgumentParser()
    add_controller_args(p, several=True)
    args = p.parse_args(["--controller-option", "a=1", "--controller", "x.py:A",
                         "--controller-option", "b=[1, 2]", "--controller", "pid",
                         "--controller-option", "c=text"])
    assert controllers_and_options(args) == (["x.py:A", "pid"],
                                             [{"a": 1, "b": [1, 2]}, {"c": "text"}])
    assert controllers_and_options(p.parse_args([])) == ([registry.DEFAULT_CONTROLLER], [{}])


def test_sweep_with_a_file_controller(tmp_path, user_file):
    from bbw_mj.studies.sweep.cases import evaluate_case
    from bbw_mj.studies.sweep.definition import sweep_from_table
    table = {"controller": "mine.py:PositionPD", "controller_options": {"kd": 0.1},
             "duration": 0.02, "fields": [{"path": "geometry.r1", "values": [0.07]}]}
    d = sweep_from_table(table, tmp_path / "s.toml", tmp_path)
    assert d.controller == f"{user_file.resolve()}:PositionPD"      # relative to the file
    task = d.task(d.cases()[0])
    assert task.controller_options == {"kd": 0.1}
    assert task.controller_sha256 == registry.file_sha256(user_file)
    from bbw_mj.studies.sweep.definition import TaskFactory
    assert TaskFactory(d).case_hash(d.cases()[0]) == task.case_hash    # the fast path agrees
    record = evaluate_case(task)
    assert record["status"] == "ok", record["reason"]
    builtin = sweep_from_table({"duration": 0.02, "fields": table["fields"]}, tmp_path / "b.toml")
    ident = builtin.task(builtin.cases()[0]).identity()
    assert "controller_options" not in ident and "controller_sha256" not in ident
    user_file.write_text(user_file.read_text() + "\n# edited\n")
    d2 = sweep_from_table(table, tmp_path / "s.toml", tmp_path)
    assert d2.task(d2.cases()[0]).case_hash != task.case_hash       # an edit is a new case
    with pytest.raises(ParameterError, match="s.toml"):
        sweep_from_table({**table, "controller": "absent.py:X"}, tmp_path / "s.toml", tmp_path)


def test_sweep_cli_runs_a_file_controller_in_worker_processes(tmp_path, user_file):
    """The sweep's controller = "mine.py:PositionPD" (relative to the sweep file), its
    options, two cases in a pool of worker processes, each resolving the file itself."""
    (tmp_path / "s.toml").write_text(
        'controller = "mine.py:PositionPD"\nduration = 0.05\n'
        "[controller_options]\nkd = 0.1\n"
        '[[fields]]\npath = "geometry.r1"\nvalues = [0.068, 0.07]\n')
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    r = cli("sweep", str(tmp_path / "s.toml"), "--workers", "2", "--no-plots", "--quiet",
            "--out", str(tmp_path / "out"), cwd=elsewhere)
    assert r.returncode == 0, r.stderr
    import csv
    rows = list(csv.DictReader(line for line in
                               (tmp_path / "out" / "results.csv").read_text().splitlines()
                               if not line.startswith("#")))
    assert [row["status"] for row in rows] == ["ok", "ok"], rows
    assert all(0 < float(row["peak_piston_error_m"]) < 5e-3 for row in rows)
