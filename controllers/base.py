"""The controller protocol: measurements and a reference in, a valve command out.

A controller never sees MuJoCo data.  The loop calls ``reset`` once with the
first sample, then ``update`` exactly once per control period; the returned
command is held (zero-order hold) until the next sample.

Two ways to write one (docs/control.md, "Compiled and Python controllers"):

* any class with the :class:`Controller` attributes and methods, in Python: the
  loop runs it sample by sample in Python;
* a subclass of :class:`CompiledController` that names two compiled functions of
  the signature (:data:`RESET_SIGNATURE`, :data:`UPDATE_SIGNATURE`) and holds their
  ``params`` and ``state`` arrays: the compiled loop (:mod:`bbw_mj.loop.compiled`)
  calls them through function-typed arguments with no Python per sample, and its own
  ``reset``/``update`` call the same functions when it runs in the Python loop.  Every
  built-in controller is one; the loop knows no controller but through this protocol.
"""

from __future__ import annotations

import re
from typing import Protocol, runtime_checkable

import numba
import numpy as np
from numba.core import types
from numba.core.dispatcher import Dispatcher
from numba.core.errors import NumbaError

from bbw_mj.errors import BbwError, ParameterError
from bbw_mj.jit import controller_jit, jit  # noqa: F401  (controller_jit: users' import)
from bbw_mj.signals import Command, Measurement, Reference


@runtime_checkable
class Controller(Protocol):
    """What the simulation loop needs from a controller."""

    name: str      #: the registry name (bbw_mj.controllers.registry), logged with every run
    period: float  #: s, the control period it was designed for
    model: object  #: its own Testbed (the reference generator maps with it), or None
    config: object  #: its configuration dataclass (logged as params), or None

    def reset(self, measurement: Measurement, reference: Reference) -> None:
        """Initialize internal states from the first sample."""

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        """One control step; the command is held until the next call."""


def saturate(u: float, limit: float = 1.0) -> float:
    """Clip the valve command to [−limit, limit]."""
    return limit if u > limit else (-limit if u < -limit else u)


#: :func:`saturate` compiled (:mod:`bbw_mj.jit`): the same source, for the compiled
#: controller blocks (Python code calls :func:`saturate`, which is faster there).
saturate_compiled = jit(saturate)

# -- compiled controllers -----------------------------------------------------------
#: numba types of a compiled controller's arrays: ``params`` read-only, ``state`` and
#: ``out`` writable; all 1-D, C-contiguous float64.
PARAMS_TYPE = types.Array(types.float64, 1, "C", readonly=True)
STATE_TYPE = types.Array(types.float64, 1, "C")
#: t s, φ rad, p1 Pa, p2 Pa, F_p N (the measurement); s_kd m, ṡ_kd, s̈_kd, s⃛_kd (reference).
_SCALARS = (types.float64,) * 9
#: ``reset(params, state, t, phi, p1, p2, pad_force, s, v, a, j) -> None``.
RESET_SIGNATURE = types.none(PARAMS_TYPE, STATE_TYPE, *_SCALARS)
#: ``update(params, state, out, t, phi, p1, p2, pad_force, s, v, a, j) -> (U_sat, U)``.
UPDATE_SIGNATURE = types.UniTuple(types.float64, 2)(PARAMS_TYPE, STATE_TYPE, STATE_TYPE,
                                                    *_SCALARS)

def reset_compiled(reset, params, state, meas: Measurement, ref: Reference) -> None:
    """Call a compiled ``reset`` (:data:`RESET_SIGNATURE`) with a measurement and a
    reference: the one place the Python loop spells out the argument order."""
    reset(params, state, meas.time, meas.pedal_angle, meas.p1, meas.p2, meas.pad_force,
          *ref.piston)


def update_compiled(update, params, state, out, meas: Measurement, ref: Reference):
    """Call a compiled ``update`` (:data:`UPDATE_SIGNATURE`); (U_saturated, U)."""
    sd, vd, ad, jd = ref.piston
    return update(params, state, out, meas.time, meas.pedal_angle, meas.p1, meas.p2,
                  meas.pad_force, sd, vd, ad, jd)


_EXPECTED = {
    "compiled_reset": "reset(params, state, t, phi, p1, p2, pad_force, s, v, a, j) -> None",
    "compiled_update": "update(params, state, out, t, phi, p1, p2, pad_force, s, v, a, j) "
                       "-> (U_saturated, U)",
}
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


class ControllerSignatureError(BbwError, TypeError):
    """A compiled controller's function does not compile for the expected signature."""


class CompiledController:
    """Base of a controller whose law is two compiled functions; the compiled loop runs it.

    The built-ins (feedback linearization, its adaptive form, PI, state feedback, the
    open-loop player) are subclasses.  A subclass sets the class attributes ``name``,
    ``term_names`` (the logged names of ``out``'s slots) and ``compiled_reset`` /
    ``compiled_update``: functions
    decorated with :func:`controller_jit` (or :func:`bbw_mj.jit.jit`) of
    :data:`RESET_SIGNATURE` and
    :data:`UPDATE_SIGNATURE` (the built-in controllers' signature), and calls
    ``super().__init__(period, params, state, model=…, config=…)``.  ``params``
    (read-only, SI) and ``state`` are copied to float64 arrays; the controller
    owns them for one run at a time.  The functions are compiled for the
    signature once, on first use (:meth:`compiled_functions`).
    """

    name = "compiled"
    term_names: tuple[str, ...] = ()
    compiled_reset = None
    compiled_update = None

    def __init__(self, period: float, params, state, *, model=None, config=None):
        self.period = float(period)
        if not self.period > 0:
            raise ParameterError("period", period, "> 0 s")
        self.model = model
        self.config = config
        self.params = _float_array(params, f"{self.name}.params")
        self.params.flags.writeable = False
        self.state = _float_array(state, f"{self.name}.state")
        self.term_names = tuple(self.term_names)
        self._out = np.zeros(len(self.term_names))
        self._functions = None

    def compiled_functions(self):
        """(reset, update) compiled for the signature, checked once; a function that
        does not compile raises :class:`ControllerSignatureError` (one line)."""
        if self._functions is None:
            self._functions = tuple(self._compiled(role, sig) for role, sig in
                                    (("compiled_reset", RESET_SIGNATURE),
                                     ("compiled_update", UPDATE_SIGNATURE)))
        for field, typ in (("params", PARAMS_TYPE), ("state", STATE_TYPE)):
            if numba.typeof(getattr(self, field)) != typ:
                raise ParameterError(f"{self.name}.{field}", numba.typeof(getattr(self, field)),
                                     f"{typ} (replaced after construction?)")
        return self._functions

    def _compiled(self, role: str, signature):
        fn = getattr(type(self), role)
        if not isinstance(fn, Dispatcher):
            raise ControllerSignatureError(
                f"controller '{self.name}': {role} = {getattr(fn, '__name__', fn)!r} is not a "
                "compiled function (decorate it with bbw_mj.controllers.base.controller_jit); "
                f"expected {_EXPECTED[role]}")
        n_args = fn.py_func.__code__.co_argcount
        if n_args != len(signature.args):
            raise ControllerSignatureError(
                f"controller '{self.name}': {role} {fn.__name__} takes {n_args} arguments, "
                f"expected {len(signature.args)}: {_EXPECTED[role]}")
        try:
            fn.compile(signature)
        except NumbaError as err:
            raise ControllerSignatureError(
                f"controller '{self.name}': {role} {fn.__name__} does not compile for "
                f"{_EXPECTED[role]} (float64 scalars, params read-only 1-D float64, state and "
                f"out 1-D float64): {_reason(err)}") from None
        return fn

    def reset(self, meas: Measurement, ref: Reference) -> None:
        reset_compiled(self.compiled_functions()[0], self.params, self.state, meas, ref)

    def update(self, meas: Measurement, ref: Reference) -> Command:
        update = (self._functions or self.compiled_functions())[1]
        valve, U = update_compiled(update, self.params, self.state, self._out, meas, ref)
        return Command(valve, U, self.terms_of(self._out))

    def terms_of(self, out) -> dict:
        """The named terms of one update from its ``out`` array (``term_names`` order)."""
        return dict(zip(self.term_names, out.tolist()))


def _float_array(values, field: str) -> np.ndarray:
    """``values`` as a fresh 1-D C-contiguous float64 array; anything else raises."""
    arr = np.asarray(values)
    if arr.ndim != 1 or arr.dtype.kind not in "iuf":
        raise ParameterError(field, f"{arr.dtype}, shape {arr.shape}",
                             "a 1-D sequence of real numbers (stored as float64)")
    return np.array(arr, dtype=np.float64, order="C")


def _reason(err: Exception) -> str:
    """The first informative line of a numba typing error, without its colours."""
    lines = [ln.strip() for ln in _ANSI.sub("", str(err)).splitlines()]
    for ln in lines:
        if ln and not ln.startswith("Failed in nopython mode pipeline"):
            return ln[:300]
    return "numba could not type it"
