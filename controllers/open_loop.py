"""Open-loop valve-command player for identification runs (steps, chirps, sequences).

Protocol-compatible with ``bbw_mj.controllers.base.Controller``: the loop calls
``update`` once per control period and holds the command.  The program is
evaluated at the sample times t_k = k·period, counted from ``reset`` (not from
the measurement's time stamp, which a sensor delay may shift).  The command is
saturated to [−1, 1]; ``Command.valve_unsaturated`` keeps the program value.
``model`` is None: :func:`bbw_mj.loop.simulate.simulate` then builds the reference
generator on the plant's testbed.

Compiled player (:mod:`bbw_mj.jit`).  Each built-in program is a ``params``
array (slots :data:`P_KIND` … and its table from :data:`P_TABLE`: step times and
values, or the samples); :func:`program_value` evaluates any of them at a
sample time, and :func:`open_loop_reset` / :func:`open_loop_update` are the
player in the compiled controllers' signature (state: :data:`S_SAMPLE`, the
samples since reset; terms :data:`TERMS`).  The programs'
``value`` and :class:`OpenLoopValve` call these, so the Python and a compiled
loop share one source.  The chirp is :func:`chirp_phase`, scipy.signal.chirp's
formulas once more: bit-identical to scipy for 'linear' and 'logarithmic'; for
'quadratic' (τ³) and 'hyperbolic' (log) scipy's numpy ufuncs run numpy's own
SIMD power/log kernels (AVX-512 here, not correctly rounded and CPU-dependent)
where this uses the C library's pow/log, so about 1 sample in 30–600 has a phase
up to 4 ulps from scipy's: |ΔU| <= amplitude·(8ε·|phase| + 4ε), ε = 2⁻⁵² (≈ 4e-12
for a 5 s sweep to 1 kHz; tests/test_open_loop.py checks it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bbw_mj.errors import ParameterError
from bbw_mj.jit import jit
from bbw_mj.signals import Command, Measurement, Reference
from bbw_mj.controllers.base import CompiledController, saturate, saturate_compiled

__all__ = ["StepProgram", "ChirpProgram", "SampledProgram", "OpenLoopValve", "as_program",
           "program_value", "open_loop_update", "open_loop_reset", "chirp_phase"]

#: Times within this fraction of a period of a sample count as that sample
#: (k·period is not exact in binary floating point).
_TIME_SLACK = 1e-6
# -- the compiled program evaluation -----------------------------------------------
#: Program kinds (params[P_KIND]).
KIND_STEPS, KIND_SAMPLED, KIND_CHIRP = 0, 1, 2
#: Chirp laws (params[P_METHOD] is the index), scipy.signal.chirp's names.
CHIRP_METHODS = ("linear", "quadratic", "logarithmic", "hyperbolic")
#: params slots: kind; the player's period (s; 0 in a program's own params); start_s;
#: sample_time_s (0: the period); chirp f0, f1 (Hz), amplitude, duration (s), offset,
#: method, log(f1/f0) (numpy's, as scipy computes it), the exponent 2.0 (read at run
#: time, so that t1² is the C library's pow as in scipy: a literal 2.0 is folded into
#: t1·t1, which differs in about 0.1 % of inputs); the table's length n; from P_TABLE
#: the table: steps' n times then n values, or the n samples.
(P_KIND, P_PERIOD, P_START, P_SAMPLE_TIME, P_F0, P_F1, P_AMPLITUDE, P_DURATION, P_OFFSET,
 P_METHOD, P_LOG_RATIO, P_TWO, P_TABLE_SIZE, P_TABLE) = range(14)
#: state slot of the player: samples since reset (k, a whole number).
S_SAMPLE = 0
N_STATE = 1
#: The player's terms (``out`` of :func:`open_loop_update`), as logged.
TERMS = ("program_time",)
T_PROGRAM_TIME = 0
#: scipy.signal.chirp's phi = −90° in rad (np.deg2rad(−90.0)): the sweep starts at U = offset.
CHIRP_PHI = -90.0 * (math.pi / 180.0)


@jit
def chirp_phase(tau, f0, t1, f1, method, log_ratio, two):
    """Phase of scipy.signal.chirp (vertex_zero) at τ, rad: its ``_chirp_phase`` formulas.

    ``method`` indexes :data:`CHIRP_METHODS`; ``log_ratio`` = log(f1/f0) (logarithmic);
    ``two`` = 2.0 (the quadratic's t1², see :data:`P_TWO`).
    """
    if method == 0:
        beta = (f1 - f0) / t1
        return 2 * math.pi * (f0 * tau + 0.5 * beta * tau * tau)
    if method == 1:
        beta = (f1 - f0) / (t1 ** two)
        return 2 * math.pi * (f0 * tau + beta * tau ** 3.0 / 3)
    if f0 == f1:
        return 2 * math.pi * f0 * tau
    if method == 2:
        beta = t1 / log_ratio
        return 2 * math.pi * beta * f0 * ((f1 / f0) ** (tau / t1) - 1.0)
    sing = -f1 * t1 / (f0 - f1)
    return 2 * math.pi * (-sing * f0) * math.log(abs(1 - tau / sing))


@jit
def program_value(params, t, period):
    """U of the program ``params`` at sample time t, s (control period ``period``)."""
    kind = params[P_KIND]
    slack = _TIME_SLACK * period
    n = int(params[P_TABLE_SIZE])
    if kind == KIND_STEPS:
        i = np.searchsorted(params[P_TABLE:P_TABLE + n], t + slack, side="right") - 1
        return params[P_TABLE + n + i] if i >= 0 else 0.0
    if kind == KIND_SAMPLED:
        dt = params[P_SAMPLE_TIME]
        if not dt > 0.0:
            dt = period
        i = math.floor((t - params[P_START]) / dt + slack / dt)
        return params[P_TABLE + i] if 0 <= i < n else 0.0
    tau = t - params[P_START]
    duration = params[P_DURATION]
    if tau < -slack or tau > duration + slack:
        return params[P_OFFSET]
    tau = 0.0 if tau < 0.0 else tau
    tau = duration if duration < tau else tau
    phase = chirp_phase(tau, params[P_F0], duration, params[P_F1], int(params[P_METHOD]),
                        params[P_LOG_RATIO], params[P_TWO])
    return params[P_OFFSET] + params[P_AMPLITUDE] * math.cos(phase + CHIRP_PHI)


@jit
def open_loop_reset(params, state, t, phi, p1, p2, pad_force, s, v, a, j):
    """Start the player (the compiled controllers' reset signature): sample count 0."""
    state[S_SAMPLE] = 0.0


@jit
def open_loop_update(params, state, out, t, phi, p1, p2, pad_force, s, v, a, j):
    """One sample of the player: (valve, unsaturated U); out[T_PROGRAM_TIME] = k·period.

    The compiled controllers' update signature: measurement (t, φ, p1, p2, F_p) and
    the reference's piston (s, ṡ, s̈, s⃛) as scalars, all unused here but the count.
    """
    k = state[S_SAMPLE]
    period = params[P_PERIOD]
    tk = k * period
    state[S_SAMPLE] = k + 1.0
    u = program_value(params, tk, period)
    out[T_PROGRAM_TIME] = tk
    return saturate_compiled(u), u


def _params(kind: int, table=(), **slots) -> np.ndarray:
    table = np.asarray(table, dtype=float).ravel()
    p = np.zeros(P_TABLE + table.size)
    p[P_KIND] = kind
    p[P_TWO] = 2.0
    for name, value in slots.items():
        p[globals()["P_" + name.upper()]] = value
    p[P_TABLE:] = table
    return p


@dataclass(frozen=True)
class StepProgram:
    """Piecewise-constant U: ``steps`` = ((t_s, U), …) with ascending t; U = 0 before the first."""

    steps: tuple

    def __post_init__(self) -> None:
        steps = tuple((float(t), float(u)) for t, u in self.steps)
        if not steps:
            raise ParameterError("steps", self.steps, "at least one (time_s, U) pair")
        times = [t for t, _ in steps]
        if any(not math.isfinite(t) or t < 0 for t in times) or \
                any(b <= a for a, b in zip(times, times[1:])):
            raise ParameterError("steps", self.steps, "strictly ascending times >= 0 s")
        if any(not math.isfinite(u) for _, u in steps):
            raise ParameterError("steps", self.steps, "finite U")
        object.__setattr__(self, "steps", steps)
        object.__setattr__(self, "_times", np.array(times))
        object.__setattr__(self, "_values", np.array([u for _, u in steps]))
        object.__setattr__(self, "params", _params(KIND_STEPS, (times, self._values),
                                                   table_size=len(times)))

    def value(self, t: float, period: float) -> float:
        """U at sample time t, s (a step at t_i acts from the first sample at or after t_i)."""
        return program_value(self.params, t, period)


@dataclass(frozen=True)
class ChirpProgram:
    """U = offset + amplitude·sin(swept phase), f0_hz → f1_hz over duration_s from start_s.

    scipy.signal.chirp's formulas with phi = −90° (the sweep starts at U = offset), in
    :func:`chirp_phase`; U = offset outside the sweep.  ``method``: 'linear', 'quadratic', 'logarithmic', 'hyperbolic'.
    """

    f0_hz: float
    f1_hz: float
    amplitude: float
    duration_s: float
    start_s: float = 0.0
    offset: float = 0.0
    method: str = "linear"

    def __post_init__(self) -> None:
        for name in ("f0_hz", "f1_hz", "duration_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(name, v, "> 0")
        for name in ("amplitude", "start_s", "offset"):
            if not math.isfinite(getattr(self, name)):
                raise ParameterError(name, getattr(self, name), "a finite number")
        if self.start_s < 0:
            raise ParameterError("start_s", self.start_s, ">= 0 s")
        if self.method not in CHIRP_METHODS:
            raise ParameterError("method", self.method,
                                 "'linear', 'quadratic', 'logarithmic' or 'hyperbolic'")
        params = _params(KIND_CHIRP, start=self.start_s, f0=self.f0_hz, f1=self.f1_hz,
                         amplitude=self.amplitude, duration=self.duration_s,
                         offset=self.offset, method=CHIRP_METHODS.index(self.method),
                         log_ratio=float(np.log(float(self.f1_hz) / float(self.f0_hz))))
        object.__setattr__(self, "params", params)

    def value(self, t: float, period: float) -> float:
        """U at sample time t, s."""
        return program_value(self.params, t, period)

    def frequency(self, t: float) -> float:
        """Instantaneous frequency at time t, Hz (scipy.signal.chirp's laws, τ = t − start_s)."""
        tau = min(max(t - self.start_s, 0.0), self.duration_s)
        f0, f1, T = self.f0_hz, self.f1_hz, self.duration_s
        if self.method == "linear":
            return f0 + (f1 - f0) * tau / T
        if self.method == "quadratic":
            return f0 + (f1 - f0) * (tau / T) ** 2
        if self.method == "logarithmic":
            return f0 * (f1 / f0) ** (tau / T)
        return f0 * f1 * T / ((f0 - f1) * tau + f1 * T)


@dataclass(frozen=True, eq=False)
class SampledProgram:
    """U[i] held over [start_s + i·sample_time_s, start_s + (i+1)·sample_time_s); 0 outside.

    ``sample_time_s`` None means the controller's period (one value per sample).
    """

    values: tuple
    sample_time_s: float | None = None
    start_s: float = 0.0

    def __post_init__(self) -> None:
        vals = np.asarray(self.values, dtype=float).ravel()
        if vals.size == 0 or not np.all(np.isfinite(vals)):
            raise ParameterError("values", "…", "a non-empty sequence of finite U")
        if self.sample_time_s is not None and not self.sample_time_s > 0:
            raise ParameterError("sample_time_s", self.sample_time_s, "> 0 s")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ParameterError("start_s", self.start_s, ">= 0 s")
        vals.flags.writeable = False
        object.__setattr__(self, "values", vals)
        object.__setattr__(self, "params", _params(
            KIND_SAMPLED, vals, start=self.start_s, sample_time=self.sample_time_s or 0.0,
            table_size=vals.size))

    def value(self, t: float, period: float) -> float:
        """U at sample time t, s."""
        return program_value(self.params, t, period)


def as_program(program):
    """A program object from a program, a list of (time_s, U) pairs (steps) or a 1-D
    array of samples (one per control period)."""
    if hasattr(program, "value"):
        return program
    if isinstance(program, np.ndarray):
        return SampledProgram(program)
    seq = list(program)
    if seq and all(isinstance(x, (tuple, list)) and len(x) == 2 for x in seq):
        return StepProgram(tuple(seq))
    return SampledProgram(tuple(seq))


class OpenLoopValve(CompiledController):
    """Plays a valve program: U(t_k) saturated to [−1, 1], held for one period.

    For a built-in program, a :class:`~bbw_mj.controllers.base.CompiledController` of
    :func:`open_loop_reset` / :func:`open_loop_update` (the compiled player); a program
    of your own (any object with ``value(t, period)``) runs in Python (``params`` None).
    """

    name = "open-loop"
    term_names = TERMS   #: names of the update's ``out`` slots (the logged terms)
    compiled_reset = open_loop_reset
    compiled_update = open_loop_update

    def __init__(self, period: float, program):
        period = float(period)
        if not period > 0:
            raise ParameterError("period", period, "> 0 s")
        self.program = as_program(program)
        self._k = 0
        if isinstance(self.program, (StepProgram, ChirpProgram, SampledProgram)):
            params = self.program.params.copy()
            params[P_PERIOD] = period
            super().__init__(period, params, np.zeros(N_STATE))
        else:
            super().__init__(period, np.zeros(0), np.zeros(N_STATE))
            #: The compiled player's params (the program's with the period) for a built-in
            #: program, else None (a program of your own: its ``value`` runs in Python).
            self.params = None

    def value(self, t: float) -> float:
        """The program's (unsaturated) U at time t, s."""
        return self.program.value(t, self.period)

    def reset(self, meas: Measurement, ref: Reference) -> None:
        self._k = 0
        if self.params is not None:
            super().reset(meas, ref)

    def update(self, meas: Measurement, ref: Reference) -> Command:
        if self.params is not None:
            return super().update(meas, ref)
        t = self._k * self.period
        self._k += 1
        u = self.value(t)
        return Command(saturate(u), u, {"program_time": t})
