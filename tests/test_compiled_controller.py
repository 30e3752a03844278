"""A user's compiled controller (bbw_mj.controllers.base.CompiledController) in the compiled loop.

The worked example examples/compiled_controller.py (P(D) on the piston position with
velocity feed-forward) runs in the compiled loop and in the Python loop with the same
bits; the same law written in Python against the Controller protocol runs in the
Python loop and gives the same bits again; a function of the wrong signature or
arrays of the wrong kind are one-line errors; an exception raised inside the user's
compiled function leaves the compiled loop as it leaves the Python one; and a second
process finds the loop and the user's functions compiled in the cache on disk.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_compiled_loop import _assert_same, _both

from bbw_mj import RunSpec
from bbw_mj.errors import ParameterError
from bbw_mj.jit import cache_dir, jit, law_cache_dir, sources_stamp
from bbw_mj.loop.channels import CHANNELS
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.scenarios import BUILTIN
from bbw_mj.physics.kinematics import LeverKinematics, kin_piston_position
from bbw_mj.signals import Command
from bbw_mj.controllers.base import (UPDATE_SIGNATURE, CompiledController, ControllerSignatureError,
                                     saturate)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "compiled_controller.py"


def _load_example():
    """examples/compiled_controller.py as the module ``compiled_controller_example`` (in
    sys.modules: numba's cache rebuilds a compiled function's globals by module name)."""
    spec = importlib.util.spec_from_file_location("compiled_controller_example", EXAMPLE)
    module = sys.modules[spec.name] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


example = _load_example()


@pytest.fixture(scope="module")
def profile():
    from bbw_mj.feel.profile import load_feel_profile
    return load_feel_profile("conventional")


def _spec(testbed, profile, setting="ideal"):
    return RunSpec.for_setting(testbed, profile, BUILTIN["fast-apply"], setting=setting)


@pytest.mark.parametrize("setting", ["ideal", "realistic"])
def test_the_example_is_bit_identical_in_both_loops(reference_testbed, profile, setting):
    spec = _spec(reference_testbed, profile, setting)
    model = spec.controller_model or spec.testbed
    a, b = _both(spec, 0.12, controller=lambda: example.PositionPD(model, 1e-4, kd=0.5))
    _assert_same(a, b)                      # a: Python loop, b: compiled loop
    assert tuple(b.terms) == example.TERMS
    assert np.ptp(b["piston_position"]) > 1e-4                          # it braked
    assert np.max(np.abs(b["tracking_error"])) < 2e-3                   # and tracked
    # the logged terms are the law's: U = p + d + ff, e = s_kd − ŝ
    assert np.array_equal(b.terms["p_term"] + b.terms["d_term"] + b.terms["ff_term"],
                          b["valve_command_unsaturated"])
    assert np.array_equal(b.terms["error"], b["piston_position_ref"] - b.terms["s_hat"])


class PythonPD:
    """The example's law in Python against bbw_mj.controllers.base.Controller (no compiled form)."""

    name = "python-pd"
    config = None

    def __init__(self, model, period, kp, kd, kff_extend, kff_retract):
        self.model, self.period = model, period
        self.kp, self.kd, self.kff_extend, self.kff_retract = kp, kd, kff_extend, kff_retract
        self.kin = LeverKinematics.from_testbed(model).params_array
        self.previous = 0.0

    def reset(self, meas, ref):
        self.previous = kin_piston_position(self.kin, meas.pedal_angle)

    def update(self, meas, ref):
        s_hat = kin_piston_position(self.kin, meas.pedal_angle)
        v_hat = (s_hat - self.previous) / self.period
        self.previous = s_hat
        s, v = ref.piston[0], ref.piston[1]
        p_term = self.kp * (s - s_hat)
        d_term = self.kd * (v - v_hat)
        ff_term = (self.kff_extend if v > 0.0 else self.kff_retract) * v
        U = p_term + d_term + ff_term
        return Command(saturate(U), U, {"p_term": p_term})


def test_a_python_controller_still_runs_in_the_python_loop(reference_testbed, profile):
    spec = _spec(reference_testbed, profile)
    compiled = example.PositionPD(reference_testbed, 1e-4, kd=0.5)
    gains = {k: compiled.config[k] for k in ("kp", "kd", "kff_extend", "kff_retract")}
    python = PythonPD(reference_testbed, 1e-4, **gains)
    a = simulate(spec.testbed, spec.feel, spec.scenario, python, duration=0.06)
    b = simulate(spec.testbed, spec.feel, spec.scenario, compiled, duration=0.06)
    assert a.info["compiled"] is False and b.info["compiled"] is True
    for name in CHANNELS:
        assert np.array_equal(a.channels[name], b.channels[name]), name
    assert np.array_equal(a.terms["p_term"], b.terms["p_term"])


# -- failure modes ------------------------------------------------------------------------
@jit
def _update_one_value(params, state, out, t, phi, p1, p2, pad_force, s, v, a, j):
    return 0.1 * (s - params[0])                         # a float, not (U_saturated, U)


@jit
def _update_two_args(params, state):
    return 0.0, 0.0


def _plain_update(params, state, out, t, phi, p1, p2, pad_force, s, v, a, j):
    return 0.0, 0.0


def _controller(update, testbed):
    class Broken(CompiledController):
        name = "broken"
        compiled_reset = example.pd_reset
        compiled_update = update

    return Broken(1e-4, example.PositionPD(testbed, 1e-4).params, np.zeros(1))


@pytest.mark.parametrize("update, says", [
    (_update_one_value, "No conversion from float64 to UniTuple(float64 x 2)"),
    (_update_two_args, "_update_two_args takes 2 arguments, expected 12"),
    (staticmethod(_plain_update),
     "is not a compiled function (decorate it with bbw_mj.controllers.base.controller_jit)"),
])
@pytest.mark.parametrize("compiled", [True, False])
def test_a_wrong_signature_is_one_line_naming_the_controller(reference_testbed, profile,
                                                             update, says, compiled):
    spec = _spec(reference_testbed, profile)
    with pytest.raises(ControllerSignatureError) as info:
        simulate(spec.testbed, spec.feel, spec.scenario, _controller(update, reference_testbed),
                 duration=0.01,
                 compiled=compiled)
    message = str(info.value)
    assert "\n" not in message and "\x1b" not in message
    assert message.startswith("controller 'broken': compiled_update")
    assert says in message
    assert "update(params, state, out, t, phi, p1, p2, pad_force, s, v, a, j)" in message


@pytest.mark.parametrize("field, params, state", [
    ("params", np.zeros((2, 3)), np.zeros(1)),
    ("params", ["a", "b"], np.zeros(1)),
    ("state", np.zeros(6), np.zeros(2, dtype=complex)),
])
def test_arrays_of_the_wrong_kind_are_refused_at_construction(field, params, state):
    class Mine(CompiledController):
        name = "mine"
        compiled_reset = example.pd_reset
        compiled_update = example.pd_update

    with pytest.raises(ParameterError, match=f"field 'mine.{field}'.*1-D sequence of real"):
        Mine(1e-4, params, state)


def test_an_array_replaced_by_the_wrong_type_is_refused_at_the_run(reference_testbed, profile):
    controller = example.PositionPD(reference_testbed, 1e-4)
    controller.params = np.array(controller.params)          # writable: not the signature's
    spec = _spec(reference_testbed, profile)
    with pytest.raises(ParameterError, match="field 'position-pd.params'.*readonly"):
        simulate(spec.testbed, spec.feel, spec.scenario, controller, duration=0.01)


@jit
def _update_dividing(params, state, out, t, phi, p1, p2, pad_force, s, v, a, j):
    u = s / params[0]                                    # params[0] = 0: ZeroDivisionError
    return u, u


@pytest.mark.parametrize("compiled", [True, False])
def test_an_exception_in_the_compiled_function_leaves_the_loop(reference_testbed, profile,
                                                              compiled):
    class Dividing(CompiledController):
        name = "dividing"
        compiled_reset = example.pd_reset
        compiled_update = _update_dividing

    spec = _spec(reference_testbed, profile)
    with pytest.raises(ZeroDivisionError):
        simulate(spec.testbed, spec.feel, spec.scenario, Dividing(1e-4, np.zeros(16), [0.0]),
                 duration=0.01, compiled=compiled)


def test_a_second_process_loads_the_loop_and_the_controller_from_the_cache(reference_testbed,
                                                                           profile):
    spec = _spec(reference_testbed, profile)
    simulate(spec.testbed, spec.feel, spec.scenario,          # compiled here, saved to disk
             example.PositionPD(reference_testbed, 1e-4, kp=20.0, kff_extend=1.0,
                                kff_retract=1.0), duration=0.01)
    code = f"""
import importlib.util, sys
spec = importlib.util.spec_from_file_location("compiled_controller_example", {str(EXAMPLE)!r})
ex = sys.modules[spec.name] = importlib.util.module_from_spec(spec); spec.loader.exec_module(ex)
from bbw_mj import load_testbed, load_feel_profile, simulate
from bbw_mj.loop.compiled import run_samples
from bbw_mj.params.scenarios import BUILTIN
tb = load_testbed("reference")
r = simulate(tb, load_feel_profile("conventional"), BUILTIN["fast-apply"],
             ex.PositionPD(tb, 1e-4, kp=20.0, kff_extend=1.0, kff_retract=1.0), duration=0.01)
assert r.info["compiled"]
for fn in (run_samples, ex.pd_reset, ex.pd_update):
    print(fn.__name__, sum(fn.stats.cache_misses.values()), sum(fn.stats.cache_hits.values()))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300,
                         check=False)
    assert out.returncode == 0, out.stderr
    lines = {ln.split()[0]: ln.split()[1:] for ln in out.stdout.splitlines()}
    for name in ("run_samples", "pd_reset", "pd_update"):
        misses, hits = map(int, lines[name])
        assert misses == 0 and hits >= 1, (name, misses, hits)


def test_the_law_s_cache_is_stamped_by_its_file_and_the_package(reference_testbed):
    """A law inlines package functions (the kinematics): its cache must see their edits.
    Its cache files are in its own folder of the package's stamp folder (the stamp of
    the compiled sources), and numba stamps them with the law's file; a plain ``jit``
    function outside the package is cached by numba alone."""
    example.PositionPD(reference_testbed, 1e-4, kp=20.0, kff_extend=1.0,
                       kff_retract=1.0).compiled_functions()
    folder = law_cache_dir(EXAMPLE, "compiled_controller_example")
    assert folder.name == "law-compiled_controller_example"
    assert folder.parent.name == f"bbw_mj-{sources_stamp()[:16]}" == cache_dir().name
    assert list(folder.rglob("compiled_controller.pd_update-*.nbi"))
    assert list(folder.rglob("compiled_controller.pd_reset-*.nbi"))
    _update_dividing.compile(UPDATE_SIGNATURE)
    assert not list(folder.parent.rglob("*_update_dividing*"))


def test_a_law_s_edit_recompiles_it_and_module_names_keep_their_entries(tmp_path):
    """The law's own file is in its stamp (numba's), and a module of another name has its
    own entries: a copy imported as a second name compiles once, then loads."""
    law = tmp_path / "law_copy.py"
    law.write_text(EXAMPLE.read_text())
    code = f"""
import importlib.util, sys
spec = importlib.util.spec_from_file_location(sys.argv[1], {str(law)!r})
ex = sys.modules[spec.name] = importlib.util.module_from_spec(spec); spec.loader.exec_module(ex)
from bbw_mj.params.testbed import load_testbed
reset, update = ex.PositionPD(load_testbed("reference"), 1e-4, kp=20.0, kff_extend=1.0,
                              kff_retract=1.0).compiled_functions()
from bbw_mj.jit import law_cache_dir
folder = law_cache_dir({str(law)!r}, sys.argv[1])
print(sorted(p.stat().st_mtime_ns for p in folder.rglob("*.nbc")))
"""

    def written(module: str) -> list[int]:
        out = subprocess.run([sys.executable, "-c", code, module], capture_output=True,
                             text=True, cwd=tmp_path, timeout=300, check=False,
                             env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")})
        assert out.returncode == 0, out.stderr
        return eval(out.stdout.splitlines()[-1])

    first = written("law_a")
    assert len(first) == 2                                  # reset and update
    assert written("law_a") == first                        # loaded, nothing rewritten
    second = written("law_b")                               # another name: its own entries
    assert len(second) == 2 and second != first
    assert written("law_a") == first
    law.write_text(law.read_text() + "# a comment\n")     # the law's own file changed
    edited = written("law_a")
    assert len(edited) == 2 and min(edited) > max(first)    # compiled again


def test_the_example_runs_as_a_script():
    """``python examples/compiled_controller.py`` (its functions are ``__main__``'s there,
    ``compiled_controller_example``'s here: separate cache entries)."""
    out = subprocess.run([sys.executable, str(EXAMPLE)], capture_output=True, text=True,
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300,
                         check=False)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert [ln.split()[0] for ln in lines] == ["compiled", "Python"]
    peaks = [ln.split("error|")[1].split("µm")[0] for ln in lines]
    assert peaks[0] == peaks[1] and float(peaks[0]) > 0
