"""Open-loop valve-command player for identification runs (steps, chirps, sequences).

Protocol-compatible with ``controllers.base.Controller``: the loop calls
``update`` once per control period and holds the command.  The program is
evaluated at the sample times t_k = k·period, counted from ``reset`` (not from
the measurement's time stamp, which a sensor delay may shift).  The command is
saturated to [−1, 1]; ``Command.valve_unsaturated`` keeps the program value.
``model`` is None: :func:`bbw_mj.loop.simulate.simulate` then builds the reference
generator on the plant's testbed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import chirp

from bbw_mj.errors import ParameterError
from bbw_mj.signals import Command, Measurement, Reference
from controllers.base import saturate

__all__ = ["StepProgram", "ChirpProgram", "SampledProgram", "OpenLoopValve", "as_program"]

#: Times within this fraction of a period of a sample count as that sample
#: (k·period is not exact in binary floating point).
_TIME_SLACK = 1e-6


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

    def value(self, t: float, period: float) -> float:
        """U at sample time t, s (a step at t_i acts from the first sample at or after t_i)."""
        i = int(np.searchsorted(self._times, t + _TIME_SLACK * period, side="right")) - 1
        return float(self._values[i]) if i >= 0 else 0.0


@dataclass(frozen=True)
class ChirpProgram:
    """U = offset + amplitude·sin(swept phase), f0_hz → f1_hz over duration_s from start_s.

    scipy.signal.chirp with phi = −90° (the sweep starts at U = offset); U = offset
    outside the sweep.  ``method``: 'linear', 'quadratic', 'logarithmic', 'hyperbolic'.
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
        if self.method not in ("linear", "quadratic", "logarithmic", "hyperbolic"):
            raise ParameterError("method", self.method,
                                 "'linear', 'quadratic', 'logarithmic' or 'hyperbolic'")

    def value(self, t: float, period: float) -> float:
        """U at sample time t, s."""
        tau = t - self.start_s
        if tau < -_TIME_SLACK * period or tau > self.duration_s + _TIME_SLACK * period:
            return float(self.offset)
        tau = min(max(tau, 0.0), self.duration_s)
        return float(self.offset + self.amplitude * chirp(tau, self.f0_hz, self.duration_s,
                                                          self.f1_hz, method=self.method,
                                                          phi=-90.0))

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

    def value(self, t: float, period: float) -> float:
        """U at sample time t, s."""
        dt = self.sample_time_s or period
        i = math.floor((t - self.start_s) / dt + _TIME_SLACK * period / dt)
        return float(self.values[i]) if 0 <= i < self.values.size else 0.0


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


class OpenLoopValve:
    """Plays a valve program: U(t_k) saturated to [−1, 1], held for one period."""

    name = "open-loop"
    config = None    #: the program is the configuration (logged as the controller's terms)

    def __init__(self, period: float, program):
        self.period = float(period)
        if not self.period > 0:
            raise ParameterError("period", period, "> 0 s")
        self.program = as_program(program)
        self.model = None
        self._k = 0

    def value(self, t: float) -> float:
        """The program's (unsaturated) U at time t, s."""
        return self.program.value(t, self.period)

    def reset(self, meas: Measurement, ref: Reference) -> None:
        self._k = 0

    def update(self, meas: Measurement, ref: Reference) -> Command:
        t = self._k * self.period
        self._k += 1
        u = self.value(t)
        return Command(saturate(u), u, {"program_time": t})
