"""The pedal-feel law, eq. (1) of the paper, and its online solver.

Eq. (1): F_p = k(s)·s + d(s)·ṡ + F_c(s), with an apply and a release parameter
set (:mod:`bbw_mj.feel.profile`).  With the thresholds G_a(s) = f_a(s) + F_c,a(s)
and G_r(s) = f_r(s) − F_c,r(s) (both strictly increasing, G_r <= G_a), the
measured pad force F (N) drives the travel s (m) by the stick/slip rule

* F > G_a(s):  ṡ = (F − G_a(s)) / d_a(s) > 0  (apply),
* F < G_r(s):  ṡ = (F − G_r(s)) / d_r(s) < 0  (release),
* otherwise    ṡ = 0                          (stick: the reference stands still),

with s clamped to [0, s_max].  :class:`PedalFeel` integrates it with implicit
Euler solved exactly per step (see ``docs/feel.md``): the new travel is the
root of g(x) = d(x)·(x − s_n) + dt·(G(x) − F), which lies strictly between s_n
and the equilibrium G(s_eq) = F, so a step can never overshoot s_eq nor jump
across the stick band, whatever dt.

The step is compiled (:func:`bbw_mj.jit.jit`) and written once:
:func:`pedal_feel_step` / :func:`pedal_feel_reset` on a read-only ``params``
array (s_max and the two sets' kernels: parametric constants or the PCHIP
pieces of a table, built by :func:`pedal_feel_params`) and a ``state`` array
(travel, velocity, phase code, the two thresholds at the travel; layout
``FEEL_*``).  :class:`PedalFeel` calls them and keeps its API; phases are the
small ints :data:`PHASE_APPLY`, :data:`PHASE_RELEASE`, :data:`PHASE_STICK`
in compiled code and strings at the class.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from bbw_mj.feel.profile import FeelProfile, FeelSet, ParametricFeelSet
from bbw_mj.jit import jit

__all__ = ["PedalFeel", "apply_threshold", "release_threshold", "static_curves",
           "quasi_static_travel", "simulate_feel", "pedal_feel_params", "pedal_feel_state",
           "pedal_feel_step", "pedal_feel_reset", "feel_kernel", "feel_threshold",
           "PHASE_APPLY", "PHASE_RELEASE", "PHASE_STICK", "PHASE_NAMES", "check_step_inputs"]

#: Absolute travel tolerance of the per-step root (m); Newton converges
#: quadratically, so the accepted root is far more accurate than this.
XTOL_M = 1e-14
_MAX_ITER = 60

Kernel = Callable[[float], tuple[float, float, float, float]]


# ------------------------------------------------------------ vectorized law


def apply_threshold(profile: FeelProfile, travel_m: Any) -> np.ndarray:
    """G_a(s) = f_a(s) + F_c,a(s) in N at travel s (m): eq. (1) with ṡ → 0⁺."""
    return profile.apply_threshold(travel_m)


def release_threshold(profile: FeelProfile, travel_m: Any) -> np.ndarray:
    """G_r(s) = f_r(s) − F_c,r(s) in N at travel s (m): eq. (1) with ṡ → 0⁻."""
    return profile.release_threshold(travel_m)


def static_curves(profile: FeelProfile, travel_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Static force–travel curves (G_a(s), G_r(s)) in N (the paper's Fig. 5)."""
    return profile.apply_threshold(travel_m), profile.release_threshold(travel_m)


def quasi_static_travel(profile: FeelProfile, force_N: Any, travel0_m: float = 0.0,
                        grid_points: int = 20001) -> np.ndarray:
    """Rate-independent limit of eq. (1): travel (m) under a slow force history (N).

    s_k = clip(s_{k−1}, G_a⁻¹(F_k), G_r⁻¹(F_k)) (a play operator), the thresholds
    inverted on a uniform grid of ``grid_points`` over [0, s_max].
    """
    s = np.linspace(0.0, profile.s_max, grid_points)
    ga, gr = static_curves(profile, s)
    f = np.asarray(force_N, dtype=float)
    lo = np.interp(f, ga, s)          # furthest-back travel still held by F (apply side)
    hi = np.interp(f, gr, s)          # furthest-forward travel F can hold (release side)
    out = np.empty_like(f)
    cur = float(travel0_m)
    for k in range(f.size):
        cur = min(max(cur, lo[k]), hi[k])
        out[k] = cur
    return out


# ------------------------------------------------------------ compiled kernels
#
# A feel set's block in params, from its offset ``base``:
#   parametric: [SET_KIND] = KIND_PARAMETRIC, then k0, F_e, 1/s_e, 1 ± c_fc, ±Fc0,
#     d0, d2/s_n² (slots PAR_*): G(s) = (k0·s + F_e·(e^(s/s_e) − 1))·(1 ± c_fc) ± Fc0,
#     d(s) = d0 + d2·(s/s_n)²;
#   table: [SET_KIND] = KIND_TABLE, [TAB_N] m knots, [TAB_XEND] the last knot,
#     [TAB_GEND], [TAB_DEND] G and d there, then from TAB_X the m knots, then
#     (m − 1) PCHIP pieces of G = f ± F_c (4 coefficients each, highest power
#     first, in t = s − x_i), then (m − 1) pieces of d; clamped flat past the last
#     knot (and the first piece extended below 0).
# The whole params array of the solver: [FEEL_SMAX] s_max, [FEEL_APPLY] and
# [FEEL_RELEASE] the offsets of the apply and release blocks.
# state: [FEEL_S] travel s (m), [FEEL_V] ṡ of the last step (m/s), [FEEL_PHASE]
# phase code of the last step, [FEEL_GA], [FEEL_GR] G_a(s), G_r(s) at s (N).

PHASE_APPLY = 1
PHASE_RELEASE = -1
PHASE_STICK = 0
#: Phase name of a code (index with the code: PHASE_NAMES[-1] is "release").
PHASE_NAMES = ("stick", "apply", "release")
_PHASE_CODES = {"apply": PHASE_APPLY, "release": PHASE_RELEASE, "stick": PHASE_STICK}

KIND_PARAMETRIC = 0
KIND_TABLE = 1
SET_KIND = 0
PAR_K0, PAR_FE, PAR_INV_SE, PAR_CF, PAR_C0, PAR_D0, PAR_D2N = range(1, 8)
TAB_N, TAB_XEND, TAB_GEND, TAB_DEND, TAB_X = range(1, 6)

FEEL_SMAX = 0
FEEL_APPLY = 1
FEEL_RELEASE = 2
_FEEL_HEADER = 3
FEEL_S, FEEL_V, FEEL_PHASE, FEEL_GA, FEEL_GR = range(5)


def _set_block(st: FeelSet, sign: float) -> np.ndarray:
    """The params block of one feel set (see the layout above); ``sign`` +1 apply, −1 release."""
    if isinstance(st, ParametricFeelSet):
        return np.array([KIND_PARAMETRIC, st.k0, st.F_e, 1.0 / st.s_e, 1.0 + sign * st.c_fc,
                         sign * st.Fc0, st.d0, st.d2 / st.s_n ** 2])
    pf, pd, pc = st.interpolators
    x = np.asarray(pf.x, dtype=float)
    cg = pf.c + sign * pc.c                  # same breakpoints: G = f ± F_c exactly
    head = [KIND_TABLE, x.size, x[-1], float(st.spring_force_N[-1] + sign * st.coulomb_force_N[-1]),
            float(st.damping_Ns_per_m[-1])]
    return np.concatenate([head, x, cg.T.ravel(), np.asarray(pd.c, dtype=float).T.ravel()])


def pedal_feel_params(profile: FeelProfile) -> np.ndarray:
    """The read-only params array of :func:`pedal_feel_step` for ``profile`` (layout ``FEEL_*``)."""
    a = _set_block(profile.apply, +1.0)
    r = _set_block(profile.release, -1.0)
    p = np.concatenate([[float(profile.s_max), _FEEL_HEADER, _FEEL_HEADER + a.size], a, r])
    p.flags.writeable = False
    return p


def pedal_feel_state() -> np.ndarray:
    """A state array for :func:`pedal_feel_step` (reset it before stepping)."""
    return np.zeros(5)


@jit
def _table_piece(params, base, s):
    """Index of the PCHIP piece of s (Python's bisect_right on the knots, minus 1, clamped)."""
    m = int(params[base + TAB_N])
    x0 = base + TAB_X
    lo = 0
    hi = m
    while lo < hi:                        # bisect_right
        mid = (lo + hi) // 2
        if s < params[x0 + mid]:
            hi = mid
        else:
            lo = mid + 1
    i = lo - 1
    if i < 0:
        i = 0
    elif i > m - 2:
        i = m - 2
    return i


@jit
def feel_kernel(params, base, s):
    """(G(s), G'(s), d(s), d'(s)) of the feel set whose block starts at ``base``."""
    if params[base + SET_KIND] == KIND_PARAMETRIC:
        k0 = params[base + PAR_K0]
        fe = params[base + PAR_FE]
        inv_se = params[base + PAR_INV_SE]
        cf = params[base + PAR_CF]
        d2n = params[base + PAR_D2N]
        e = math.exp(s * inv_se)
        return ((k0 * s + fe * (e - 1.0)) * cf + params[base + PAR_C0],
                (k0 + fe * inv_se * e) * cf,
                params[base + PAR_D0] + d2n * s * s, 2.0 * d2n * s)
    if s >= params[base + TAB_XEND]:
        return params[base + TAB_GEND], 0.0, params[base + TAB_DEND], 0.0
    m = int(params[base + TAB_N])
    i = _table_piece(params, base, s)
    t = s - params[base + TAB_X + i]
    g0 = base + TAB_X + m + 4 * i
    d0 = base + TAB_X + m + 4 * (m - 1) + 4 * i
    a = params[g0]
    b = params[g0 + 1]
    c = params[g0 + 2]
    d = params[g0 + 3]
    p = params[d0]
    q = params[d0 + 1]
    r = params[d0 + 2]
    u = params[d0 + 3]
    return (((a * t + b) * t + c) * t + d, (3.0 * a * t + 2.0 * b) * t + c,
            ((p * t + q) * t + r) * t + u, (3.0 * p * t + 2.0 * q) * t + r)


@jit
def feel_threshold(params, base, s):
    """G(s) alone (the static threshold) of the feel set whose block starts at ``base``."""
    if params[base + SET_KIND] == KIND_PARAMETRIC:
        return ((params[base + PAR_K0] * s
                 + params[base + PAR_FE] * (math.exp(s * params[base + PAR_INV_SE]) - 1.0))
                * params[base + PAR_CF] + params[base + PAR_C0])
    if s >= params[base + TAB_XEND]:
        return params[base + TAB_GEND]
    m = int(params[base + TAB_N])
    i = _table_piece(params, base, s)
    t = s - params[base + TAB_X + i]
    g0 = base + TAB_X + m + 4 * i
    return ((params[g0] * t + params[g0 + 1]) * t + params[g0 + 2]) * t + params[g0 + 3]


def _kernel(st: FeelSet, sign: float) -> tuple[Kernel, Callable]:
    """Python callables (full kernel, threshold) of one set: the compiled kernels on its block."""
    block = _set_block(st, sign)
    block.flags.writeable = False

    def full(s: float) -> tuple[float, float, float, float]:
        return feel_kernel(block, 0, float(s))

    def thr(s: float) -> float:
        return feel_threshold(block, 0, float(s))

    return full, thr


# ------------------------------------------------------------------- solver


@jit
def _solve(params, base, s0, F, dt, lo, hi, lo_known, hi_known):
    """Root of g(x) = d(x)(x − s0) + dt(G(x) − F) in [lo, hi] (end stop if none).

    ``lo_known``/``hi_known``: g(lo) < 0 / g(hi) > 0 is known; an end with
    unknown sign is an end stop (0 or s_max), returned if g keeps its sign there.
    """
    G, Gp, d, dp = feel_kernel(params, base, s0)
    x = s0 - dt * (G - F) / (d + dt * Gp)     # linearized implicit step from s0
    applying = lo_known                         # apply: bracket [s0, s_max]
    if (x <= s0) if applying else (x >= s0):    # step below the travel resolution
        return s0
    for _ in range(_MAX_ITER):
        if x >= hi or x <= lo:                  # outside the bracket
            end = hi if x >= hi else lo
            if not (hi_known if x >= hi else lo_known):
                G, Gp, d, dp = feel_kernel(params, base, end)   # probe the end stop
                g = d * (end - s0) + dt * (G - F)
                if (g <= 0.0) if end == hi else (g >= 0.0):
                    return end                  # clamped at the end stop
                if end == hi:
                    hi_known = True
                else:
                    lo_known = True
            x = 0.5 * (lo + hi)
        G, Gp, d, dp = feel_kernel(params, base, x)
        g = d * (x - s0) + dt * (G - F)
        if g > 0.0:
            hi = x
            hi_known = True
        elif g < 0.0:
            lo = x
            lo_known = True
        else:
            break
        gp = dp * (x - s0) + d + dt * Gp
        xn = x - g / gp if gp > 0.0 else 0.5 * (lo + hi)
        if abs(xn - x) <= XTOL_M or hi - lo <= XTOL_M:   # converged
            break
        x = xn
    # never past the equilibrium: F − G(x) keeps the sign it had at s0
    if applying:
        return x if G <= F else lo
    return x if G >= F else hi


@jit
def pedal_feel_reset(params, state, travel):
    """At rest (ṡ = 0, stick) at ``travel`` in [0, s_max] m (the caller checks the range)."""
    state[FEEL_S] = travel
    state[FEEL_V] = 0.0
    state[FEEL_PHASE] = PHASE_STICK
    state[FEEL_GA] = feel_threshold(params, int(params[FEEL_APPLY]), travel)
    state[FEEL_GR] = feel_threshold(params, int(params[FEEL_RELEASE]), travel)


@jit
def pedal_feel_step(params, state, F, dt):
    """One implicit-Euler step of eq. (1) under pad force F (N) over dt (s).

    Returns (s m, ṡ m/s, phase code); F finite and dt > 0 (the caller checks).
    """
    s0 = state[FEEL_S]
    smax = params[FEEL_SMAX]
    if F > state[FEEL_GA] and s0 < smax:
        s1 = _solve(params, int(params[FEEL_APPLY]), s0, F, dt, s0, smax, True, False)
    elif F < state[FEEL_GR] and s0 > 0.0:
        s1 = _solve(params, int(params[FEEL_RELEASE]), s0, F, dt, 0.0, s0, False, True)
    else:
        state[FEEL_V] = 0.0
        state[FEEL_PHASE] = PHASE_STICK
        return s0, 0.0, PHASE_STICK
    v = (s1 - s0) / dt
    phase = PHASE_APPLY if s1 > s0 else (PHASE_RELEASE if s1 < s0 else PHASE_STICK)
    state[FEEL_S] = s1
    state[FEEL_V] = v
    state[FEEL_PHASE] = phase
    if s1 != s0:
        state[FEEL_GA] = feel_threshold(params, int(params[FEEL_APPLY]), s1)
        state[FEEL_GR] = feel_threshold(params, int(params[FEEL_RELEASE]), s1)
    return s1, v, phase


@jit
def _simulate(params, state, force, dt, s, v, ph):
    for k in range(force.size):
        s[k], v[k], ph[k] = pedal_feel_step(params, state, force[k], dt)


def check_step_inputs(force_N: Any, dt_s: Any) -> tuple[float, float]:
    """(F, dt) as floats, or ValueError unless F is finite and dt > 0 (what the step needs)."""
    F = float(force_N)
    dt = float(dt_s)
    if not (dt > 0.0 and dt < math.inf) or F != F or F in (math.inf, -math.inf):
        raise ValueError(f"step needs finite force_N and dt_s > 0, got {force_N!r}, {dt_s!r}")
    return F, dt


class PedalFeel:
    """Online solver of eq. (1): measured pad force (N) in, reference travel (m) out.

    Implicit Euler, solved exactly per step (safeguarded Newton on a bracket), so
    any dt > 0 is stable, never overshoots the equilibrium and never chatters
    across the stick band.  ``step`` is :func:`pedal_feel_step` (compiled) on
    ``params_array`` and ``state_array``.
    """

    __slots__ = ("_profile", "_smax", "params_array", "state_array")

    def __init__(self, profile: FeelProfile, travel_m: float = 0.0):
        if not isinstance(profile, FeelProfile):
            raise TypeError(f"PedalFeel needs a FeelProfile, got {type(profile).__name__}")
        self._profile = profile
        self._smax = float(profile.s_max)
        self.params_array = pedal_feel_params(profile)
        self.state_array = pedal_feel_state()
        self.reset(travel_m)

    # ---------------------------------------------------------------- state
    @property
    def profile(self) -> FeelProfile:
        """The profile this solver integrates."""
        return self._profile

    @property
    def travel_m(self) -> float:
        """Pad travel s after the last step, m."""
        return float(self.state_array[FEEL_S])

    @property
    def velocity_mps(self) -> float:
        """ṡ = (s_{n+1} − s_n)/dt of the last step, m/s (0 while sticking)."""
        return float(self.state_array[FEEL_V])

    @property
    def phase(self) -> str:
        """Motion in the last step: 'apply' (ṡ > 0), 'release' (ṡ < 0) or 'stick'."""
        return PHASE_NAMES[int(self.state_array[FEEL_PHASE])]

    @property
    def phase_code(self) -> int:
        """The phase as a code: PHASE_APPLY (+1), PHASE_RELEASE (−1) or PHASE_STICK (0)."""
        return int(self.state_array[FEEL_PHASE])

    def reset(self, travel_m: float = 0.0) -> None:
        """Start at rest (ṡ = 0, phase 'stick') at travel ``travel_m`` in [0, s_max] m."""
        s = float(travel_m)
        if not 0.0 <= s <= self._smax:
            raise ValueError(f"travel_m = {travel_m!r} outside [0, s_max = {self._smax:g}] m")
        pedal_feel_reset(self.params_array, self.state_array, s)

    # ----------------------------------------------------------------- step
    def step(self, force_N: float, dt_s: float) -> tuple[float, float]:
        """Advance by ``dt_s`` (s) under pad force ``force_N`` (N); return (s m, ṡ m/s)."""
        F, dt = check_step_inputs(force_N, dt_s)
        s, v, _ = pedal_feel_step(self.params_array, self.state_array, F, dt)
        return s, v


def simulate_feel(profile: FeelProfile, force_N: Any, dt_s: float,
                  travel0_m: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run :class:`PedalFeel` over a sampled force history (N) at period ``dt_s`` (s).

    Sample k is the force held during step k; returns (s after step k in m,
    ṡ in m/s, phase code: +1 apply, −1 release, 0 stick).
    """
    f = np.asarray(force_N, dtype=float)
    pf = PedalFeel(profile, travel0_m)
    s = np.empty(f.size)
    v = np.empty(f.size)
    ph = np.empty(f.size, dtype=np.int8)
    if f.ndim != 1:
        for fk in f.tolist():              # what PedalFeel.step says to a non-number
            check_step_inputs(fk, dt_s)
    if f.size:                             # PedalFeel.step's checks, before any step
        check_step_inputs(f[0], dt_s)
        bad = ~np.isfinite(f)
        if bad.any():
            check_step_inputs(f[int(np.argmax(bad))], dt_s)
        _simulate(pf.params_array, pf.state_array, np.ascontiguousarray(f), float(dt_s), s, v, ph)
    return s, v, ph
