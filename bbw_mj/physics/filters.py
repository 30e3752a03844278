"""Filtered differentiation (the paper's Fig. 4): state-variable and derivative filters.

Both are unity-DC-gain low-passes H(s) = a_n / (s^n + a_1·s^(n−1) + … + a_n) in
controllable-canonical (companion) form whose state is the filtered signal and
its first n−1 time derivatives, x = [y, y', …, y^(n−1)]: position, velocity,
acceleration and jerk of a reference are consistent by construction.  They are
discretized exactly for the sample period (one matrix exponential of an augmented
matrix, taken in time-scaled coordinates for conditioning):

* ``hold="zoh"`` (default): the input is held over each period,
  x[k+1] = Ad·x[k] + Bd·u[k], Ad = exp(A·dt), Bd = ∫₀^dt exp(A·τ)dτ·B;
* ``hold="foh"``: the input is linear between samples (triangle hold),
  x[k] = Ad·x[k−1] + B0·u[k−1] + B1·u[k], output at the instant of u[k].

Caveat (measured, docs/feel.md): with "zoh" the highest state y^(n−1) sees the
staircase of the held input and is off by −a_n·dt²/12·u̇(t − dt/2) (a_n = ω^n
for critical poles) from the filter driven by the smooth signal: the jerk of a
4th-order 100 Hz filter at dt = 1e-4 s is off by 3.4 % of the jerk of a 10 Hz
sine and by 330 % at 1 Hz.  Use order >= 5 (1.1e-3 at 1 Hz) or ``hold="foh"``
(8.7e-6 at 1 Hz) when the top derivative matters.  One small mat-vec per step.

The step itself is compiled (:func:`bbw_mj.jit.jit`), written once and called
by the classes here and by compiled code: :func:`state_variable_filter_step` /
:func:`state_variable_filter_reset` and :func:`derivative_filter_step` /
:func:`derivative_filter_reset`, on a read-only ``params`` array (the discrete
matrices, filled at construction: the matrix exponential stays in Python) and a
``state`` array updated in place; the layouts are the ``SVF_*`` and ``DF_*``
slot constants below, and each class exposes its two arrays as ``params_array``
and ``state_array``.  The state-variable filter's mat-vec Ad·x is numpy's
(BLAS dgemv, through numba's ``np.dot``), so the compiled step rounds exactly
like the numpy expression it replaced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from bbw_mj.errors import ParameterError
from bbw_mj.jit import jit
from bbw_mj.params.fields import check_fields, option, quantity

__all__ = ["StateVariableFilterParams", "DerivativeFilterParams", "StateVariableFilter",
           "DerivativeFilter", "filter_poles", "companion_matrices", "hold_discretize",
           "state_variable_filter_params", "state_variable_filter_state",
           "state_variable_filter_step", "state_variable_filter_reset",
           "derivative_filter_params", "derivative_filter_state",
           "derivative_filter_step", "derivative_filter_reset"]

_HOLDS = ("zoh", "foh")
_HOLD_DOC = "input between samples: 'zoh' held constant, 'foh' linear (triangle hold)"


def _check_int(obj: object, name: str) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParameterError(name, value, "an integer", "wrong type")


def _check_nyquist(bandwidth_hz: float, dt_s: float) -> None:
    nyq = 0.5 / dt_s
    if not bandwidth_hz < nyq:
        raise ParameterError("bandwidth_hz", bandwidth_hz,
                             f"0 < x < {nyq:g} Hz (Nyquist frequency 1/(2·dt_s) of dt_s = {dt_s:g} s)",
                             "bandwidth at or above the Nyquist frequency")


@dataclass(frozen=True)
class StateVariableFilterParams:
    """Parameters of :class:`StateVariableFilter` (validated, field-named errors)."""

    order: int = option("filter order n: states y … y^(n−1); jerk y''' needs n >= 4",
                        default=4, ge=2, le=8)
    bandwidth_hz: float = quantity("Hz", "pole frequency ω/2π (critical: all poles at −ω; "
                                   "butterworth: pole radius = −3 dB frequency)",
                                   default=100.0, gt=0.0)
    dt_s: float = quantity("s", "sample period of the zero-order-hold discretization",
                           default=1e-4, gt=0.0, le=1.0)
    kind: str = option("pole pattern: 'critical' (no overshoot) or 'butterworth'",
                       default="critical", choices=("critical", "butterworth"))
    hold: str = option(_HOLD_DOC, default="zoh", choices=_HOLDS)

    def __post_init__(self) -> None:
        _check_int(self, "order")
        check_fields(self)
        _check_nyquist(self.bandwidth_hz, self.dt_s)


@dataclass(frozen=True)
class DerivativeFilterParams:
    """Parameters of :class:`DerivativeFilter` (validated, field-named errors)."""

    bandwidth_hz: float = quantity("Hz", "natural frequency ω/2π of the 2nd-order low-pass",
                                   default=200.0, gt=0.0)
    dt_s: float = quantity("s", "sample period of the zero-order-hold discretization",
                           default=1e-4, gt=0.0, le=1.0)
    damping: float = quantity("1", "damping ratio ζ (1/√2: Butterworth, 1: critical)",
                              default=1.0 / math.sqrt(2.0), gt=0.0, le=10.0)
    hold: str = option(_HOLD_DOC, default="zoh", choices=_HOLDS)

    def __post_init__(self) -> None:
        check_fields(self)
        _check_nyquist(self.bandwidth_hz, self.dt_s)


def filter_poles(order: int, omega_rad_s: float, kind: str) -> np.ndarray:
    """Continuous poles (rad/s): n at −ω ('critical') or Butterworth on radius ω."""
    if kind == "critical":
        return np.full(order, -float(omega_rad_s), dtype=complex)
    if kind == "butterworth":
        k = np.arange(1, order + 1)
        return omega_rad_s * np.exp(1j * np.pi * (2 * k + order - 1) / (2 * order))
    raise ValueError(f"unknown kind {kind!r}")


def companion_matrices(den: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of a_n/(s^n + a_1 s^(n−1) + … + a_n) with state [y, y', …, y^(n−1)].

    ``den`` = [1, a_1, …, a_n] (monic, descending powers).
    """
    den = np.asarray(den, dtype=float)
    n = den.size - 1
    A = np.zeros((n, n))
    A[np.arange(n - 1), np.arange(1, n)] = 1.0
    A[-1, :] = -den[:0:-1]                 # −[a_n, a_{n−1}, …, a_1]
    B = np.zeros(n)
    B[-1] = den[-1]
    return A, B


def hold_discretize(den_normalized: np.ndarray, omega_rad_s: float,
                    dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact (Ad, Γ1, Γ2) of the companion filter with den(s) = den_normalized(s/ω)·ω^n.

    Ad = exp(A·dt), Γ1 = ∫₀^dt exp(A·τ)dτ·B (the ZOH input vector Bd) and
    Γ2 = (1/dt)∫₀^dt exp(A·(dt−τ))·τ dτ·B (FOH: B0 = Γ1 − Γ2, B1 = Γ2), from one
    exponential of [[A·dt, B·dt, 0], [0, 0, 1], [0, 0, 0]].  It is taken in scaled
    coordinates z_k = y^(k)/ω^k (entries O(1)) and mapped back with T = diag(ω^k).
    """
    A1, B1 = companion_matrices(den_normalized)
    n = A1.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = A1 * (omega_rad_s * dt_s)
    M[:n, n] = B1 * (omega_rad_s * dt_s)
    M[n, n + 1] = 1.0
    E = expm(M)
    scale = omega_rad_s ** np.arange(n)
    Ad = E[:n, :n] * scale[:, None] / scale[None, :]
    return Ad, E[:n, n] * scale, E[:n, n + 1] * scale


# ------------------------------------------------------------- compiled steps
#
# State-variable filter of order n.  params (read-only, 2 + n² + 2n slots):
#   [SVF_ORDER] n, [SVF_FOH] 1.0 for "foh" else 0.0, then from SVF_AD the n×n
#   matrix Ad row-major, then B0 (n; zeros for "zoh") and B1 (n; Bd for "zoh").
# state (1 + 2n slots): [SVF_U] the previous input (FOH), from SVF_X the filter
#   state x = [y, y', …, y^(n−1)], then n work slots (the mat-vec's output).
SVF_ORDER = 0
SVF_FOH = 1
SVF_AD = 2
SVF_U = 0
SVF_X = 1

# Derivative filter (order 2).  params (8 slots): Ad = [[DF_A, DF_B], [DF_C, DF_D]],
#   B0 = (DF_E0, DF_F0), B1 = (DF_E1, DF_F1).  state (3 slots): [DF_Y] filtered
#   value, [DF_YD] its derivative, [DF_U] the previous input.
DF_A, DF_B, DF_C, DF_D, DF_E0, DF_F0, DF_E1, DF_F1 = range(8)
DF_Y = 0
DF_YD = 1
DF_U = 2


def state_variable_filter_params(Ad: np.ndarray, B0: np.ndarray, B1: np.ndarray,
                                 hold: str) -> np.ndarray:
    """The read-only params array of :func:`state_variable_filter_step` (layout ``SVF_*``)."""
    n = Ad.shape[0]
    p = np.empty(SVF_AD + n * n + 2 * n)
    p[SVF_ORDER] = n
    p[SVF_FOH] = 1.0 if hold == "foh" else 0.0
    p[SVF_AD:SVF_AD + n * n] = np.asarray(Ad, dtype=float).ravel()
    p[SVF_AD + n * n:SVF_AD + n * n + n] = B0
    p[SVF_AD + n * n + n:] = B1
    p.flags.writeable = False
    return p


def state_variable_filter_state(order: int) -> np.ndarray:
    """A zero state array for a filter of ``order`` (layout ``SVF_*``)."""
    return np.zeros(SVF_X + 2 * order)


@jit
def state_variable_filter_reset(params, state, value):
    """At rest at ``value``: y = value, all derivatives 0, previous input = value."""
    n = int(params[SVF_ORDER])
    state[SVF_U] = value
    state[SVF_X] = value
    for i in range(1, n):
        state[SVF_X + i] = 0.0


@jit
def state_variable_filter_step(params, state, u):
    """One step with input sample u; the new x is ``state[SVF_X:SVF_X + n]``.

    "zoh": x ← Ad·x + Bd·u; "foh": x ← Ad·x + B0·u⁻ + B1·u, u⁻ ← u.  The sums
    run as in the numpy form (Ad·x by BLAS dgemv, then the input terms added
    one vector at a time), so the result is bit-identical to it.
    """
    n = int(params[SVF_ORDER])
    nn = n * n
    ad = params[SVF_AD:SVF_AD + nn].reshape((n, n))
    x = state[SVF_X:SVF_X + n]
    work = state[SVF_X + n:SVF_X + 2 * n]
    np.dot(ad, x, work)
    b0 = SVF_AD + nn
    b1 = b0 + n
    if params[SVF_FOH] != 0.0:
        up = state[SVF_U]
        for i in range(n):
            v = work[i] + params[b0 + i] * up
            x[i] = v + params[b1 + i] * u
        state[SVF_U] = u
    else:
        for i in range(n):
            x[i] = work[i] + params[b1 + i] * u


@jit
def _state_variable_filter_step_copy(params, state, u):
    """:func:`state_variable_filter_step`, returning a fresh copy of x (for the class)."""
    state_variable_filter_step(params, state, u)
    n = int(params[SVF_ORDER])
    return state[SVF_X:SVF_X + n].copy()


def derivative_filter_params(Ad: np.ndarray, B0: np.ndarray, B1: np.ndarray) -> np.ndarray:
    """The read-only params array of :func:`derivative_filter_step` (layout ``DF_*``)."""
    (a, b), (c, d) = np.asarray(Ad, dtype=float).tolist()
    e0, f0 = np.asarray(B0, dtype=float).tolist()
    e1, f1 = np.asarray(B1, dtype=float).tolist()
    p = np.array([a, b, c, d, e0, f0, e1, f1])
    p.flags.writeable = False
    return p


def derivative_filter_state() -> np.ndarray:
    """A zero state array (layout ``DF_*``)."""
    return np.zeros(3)


@jit
def derivative_filter_reset(state, value):
    """At rest at ``value`` (derivative 0; previous input = value)."""
    state[DF_Y] = value
    state[DF_YD] = 0.0
    state[DF_U] = value


@jit
def derivative_filter_step(params, state, u):
    """One step with input sample u; returns (filtered, derivative) after it.

    [y, ẏ] ← Ad·[y, ẏ] + B0·u⁻ + B1·u (B0 = 0 for "zoh"), u⁻ ← u.
    """
    y = state[DF_Y]
    yd = state[DF_YD]
    up = state[DF_U]
    y1 = params[DF_A] * y + params[DF_B] * yd + params[DF_E0] * up + params[DF_E1] * u
    yd1 = params[DF_C] * y + params[DF_D] * yd + params[DF_F0] * up + params[DF_F1] * u
    state[DF_Y] = y1
    state[DF_YD] = yd1
    state[DF_U] = u
    return y1, yd1


class _HoldFilter:
    """Common core: companion low-pass, exact ZOH/FOH, state [y, y', …, y^(n−1)]."""

    def __init__(self, poles: np.ndarray, omega: float, dt_s: float, hold: str):
        self.poles = poles                                  # rad/s, continuous
        den1 = np.real(np.poly(poles / omega))              # monic, normalized to ω = 1
        den = den1 * omega ** np.arange(den1.size)          # [1, a_1, …, a_n]
        self.A, self.B = companion_matrices(den)
        self.Ad, self.Bd, g2 = hold_discretize(den1, omega, dt_s)
        if hold == "zoh":                                   # x⁺ = Ad·x + Bd·u (u held)
            self.B0, self.B1 = np.zeros_like(self.Bd), self.Bd
        else:                                               # x⁺ = Ad·x + B0·u⁻ + B1·u
            self.B0, self.B1 = self.Bd - g2, g2
        for arr in (self.A, self.B, self.Ad, self.Bd, self.B0, self.B1):
            arr.flags.writeable = False
        self.dt_s = dt_s
        self.hold = hold

    @property
    def dc_gain(self) -> float:
        """Discrete DC gain (first state per unit constant input); 1 up to rounding."""
        n = self.Ad.shape[0]
        return float(np.linalg.solve(np.eye(n) - self.Ad, self.B0 + self.B1)[0])


class StateVariableFilter(_HoldFilter):
    """Unity-DC-gain low-pass of ``order`` with state [y, y', …, y^(order−1)] (units of u/sⁱ).

    ``kind="critical"`` (default) puts all poles at −ω = −2π·bandwidth_hz: a
    monotone step response that never overshoots (a reference must not overshoot
    into an end stop).  ``kind="butterworth"``: Butterworth poles on radius ω.
    Jerk (the third derivative) needs ``order >= 4`` (and, with ``hold="zoh"``,
    is only accurate as a non-top state, i.e. order >= 5; see the module doc).
    Exact discretization for ``dt_s``; ``step`` is one order × order mat-vec.
    """

    def __init__(self, order: int = 4, bandwidth_hz: float = 100.0, dt_s: float = 1e-4,
                 kind: str = "critical", hold: str = "zoh"):
        self.params = StateVariableFilterParams(order=order, bandwidth_hz=bandwidth_hz,
                                                dt_s=dt_s, kind=kind, hold=hold)
        omega = 2.0 * math.pi * bandwidth_hz
        super().__init__(filter_poles(order, omega, kind), omega, dt_s, hold)
        self.order = order
        self.params_array = state_variable_filter_params(self.Ad, self.B0, self.B1, hold)
        self.state_array = state_variable_filter_state(order)
        self.reset(0.0)

    @property
    def state(self) -> np.ndarray:
        """[y, y', …, y^(order−1)] after the last step (read-only array).

        The array ``step`` returned, unless compiled code has stepped
        ``state_array`` since (then a fresh read-only copy of it).
        """
        x = self._x
        now = self.state_array[SVF_X:SVF_X + self.order]
        if not np.array_equal(x, now):
            x = now.copy()
            x.flags.writeable = False
            self._x = x
        return x

    def reset(self, value: float = 0.0) -> np.ndarray:
        """Start at rest at ``value``: y = value, all derivatives 0 (also the held input)."""
        state_variable_filter_reset(self.params_array, self.state_array, float(value))
        x = self.state_array[SVF_X:SVF_X + self.order].copy()
        x.flags.writeable = False
        self._x = x
        return x

    def step(self, u: float) -> np.ndarray:
        """Filter one input sample u; return [y, y', …] after the step (fresh, read-only).

        "zoh": u is held over the next dt_s, the result is the state dt_s later.
        "foh": u is the sample at the current instant (linear from the previous
        one), the result is the state at this instant.  Later steps never modify
        a returned array.  (Compiled: :func:`state_variable_filter_step`.)
        """
        x = _state_variable_filter_step_copy(self.params_array, self.state_array, float(u))
        x.flags.writeable = False
        self._x = x
        return x


class DerivativeFilter(_HoldFilter):
    """2nd-order low-pass ω²/(s² + 2ζω·s + ω²) of a measured signal: (filtered, derivative).

    Used for dF_p/dt (N/s) from the strain-gauge force (N).  Default ζ = 1/√2
    (Butterworth: maximally flat magnitude, DC group delay 2ζ/ω = 1.1 ms at
    200 Hz against 1.6 ms for ζ = 1; 4.3 % step overshoot).  Exact
    discretization for ``dt_s`` (``hold`` as in :class:`StateVariableFilter`).
    """

    def __init__(self, bandwidth_hz: float = 200.0, dt_s: float = 1e-4,
                 damping: float = 1.0 / math.sqrt(2.0), hold: str = "zoh"):
        self.params = DerivativeFilterParams(bandwidth_hz=bandwidth_hz, dt_s=dt_s,
                                             damping=damping, hold=hold)
        omega = 2.0 * math.pi * bandwidth_hz
        poles = omega * np.roots([1.0, 2.0 * damping, 1.0]).astype(complex)
        super().__init__(poles, omega, dt_s, hold)
        self.params_array = derivative_filter_params(self.Ad, self.B0, self.B1)
        self.state_array = derivative_filter_state()
        self.reset(0.0)

    @property
    def value(self) -> float:
        """Filtered signal after the last step (units of the input)."""
        return float(self.state_array[DF_Y])

    @property
    def derivative(self) -> float:
        """Derivative of the filtered signal after the last step (input units per s)."""
        return float(self.state_array[DF_YD])

    @property
    def state(self) -> np.ndarray:
        """[filtered, derivative] after the last step (a new array)."""
        return self.state_array[DF_Y:DF_YD + 1].copy()

    def reset(self, value: float = 0.0) -> None:
        """Start at rest at ``value`` (derivative 0; also the held input)."""
        derivative_filter_reset(self.state_array, float(value))

    def step(self, u: float) -> tuple[float, float]:
        """Filter one sample u; return (filtered, derivative) after the step (see hold).

        (Compiled: :func:`derivative_filter_step`.)
        """
        return derivative_filter_step(self.params_array, self.state_array, float(u))
