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
"""

from __future__ import annotations

import math
from bisect import bisect_right
from typing import Any, Callable

import numpy as np

from bbw_mj.feel.profile import FeelProfile, FeelSet, ParametricFeelSet, TableFeelSet

__all__ = ["PedalFeel", "apply_threshold", "release_threshold", "static_curves",
           "quasi_static_travel", "simulate_feel"]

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


# ------------------------------------------------------------ scalar kernels


def _parametric_kernel(st: ParametricFeelSet, sign: float) -> tuple[Kernel, Callable]:
    k0, fe, inv_se = st.k0, st.F_e, 1.0 / st.s_e
    cf = 1.0 + sign * st.c_fc
    c0 = sign * st.Fc0
    d0, d2n = st.d0, st.d2 / st.s_n ** 2
    exp = math.exp

    def full(s: float) -> tuple[float, float, float, float]:
        e = exp(s * inv_se)
        return ((k0 * s + fe * (e - 1.0)) * cf + c0, (k0 + fe * inv_se * e) * cf,
                d0 + d2n * s * s, 2.0 * d2n * s)

    def thr(s: float) -> float:
        return (k0 * s + fe * (exp(s * inv_se) - 1.0)) * cf + c0

    return full, thr


def _table_kernel(st: TableFeelSet, sign: float) -> tuple[Kernel, Callable]:
    pf, pd, pc = st.interpolators
    x = [float(v) for v in pf.x]
    cg = pf.c + sign * pc.c                  # same breakpoints: G = f ± F_c exactly
    g_coef = [tuple(float(v) for v in cg[:, i]) for i in range(cg.shape[1])]
    d_coef = [tuple(float(v) for v in pd.c[:, i]) for i in range(pd.c.shape[1])]
    last = len(x) - 2
    x_end = x[-1]
    g_end = float(st.spring_force_N[-1] + sign * st.coulomb_force_N[-1])
    d_end = float(st.damping_Ns_per_m[-1])

    def full(s: float) -> tuple[float, float, float, float]:
        if s >= x_end:
            return g_end, 0.0, d_end, 0.0
        i = bisect_right(x, s) - 1
        if i < 0:
            i = 0
        elif i > last:
            i = last
        t = s - x[i]
        a, b, c, d = g_coef[i]
        p, q, r, u = d_coef[i]
        return (((a * t + b) * t + c) * t + d, (3.0 * a * t + 2.0 * b) * t + c,
                ((p * t + q) * t + r) * t + u, (3.0 * p * t + 2.0 * q) * t + r)

    def thr(s: float) -> float:
        if s >= x_end:
            return g_end
        i = bisect_right(x, s) - 1
        if i < 0:
            i = 0
        elif i > last:
            i = last
        t = s - x[i]
        a, b, c, d = g_coef[i]
        return ((a * t + b) * t + c) * t + d

    return full, thr


def _kernel(st: FeelSet, sign: float) -> tuple[Kernel, Callable]:
    if isinstance(st, ParametricFeelSet):
        return _parametric_kernel(st, sign)
    return _table_kernel(st, sign)


# ------------------------------------------------------------------- solver


class PedalFeel:
    """Online solver of eq. (1): measured pad force (N) in, reference travel (m) out.

    Implicit Euler, solved exactly per step (safeguarded Newton on a bracket), so
    any dt > 0 is stable, never overshoots the equilibrium and never chatters
    across the stick band.  ``step`` costs a few µs in CPython (docs/feel.md).
    """

    __slots__ = ("_profile", "_smax", "_a_full", "_a_thr", "_r_full", "_r_thr",
                 "_s", "_v", "_phase", "_ga", "_gr")

    def __init__(self, profile: FeelProfile, travel_m: float = 0.0):
        if not isinstance(profile, FeelProfile):
            raise TypeError(f"PedalFeel needs a FeelProfile, got {type(profile).__name__}")
        self._profile = profile
        self._smax = float(profile.s_max)
        self._a_full, self._a_thr = _kernel(profile.apply, +1.0)
        self._r_full, self._r_thr = _kernel(profile.release, -1.0)
        self.reset(travel_m)

    # ---------------------------------------------------------------- state
    @property
    def profile(self) -> FeelProfile:
        """The profile this solver integrates."""
        return self._profile

    @property
    def travel_m(self) -> float:
        """Pad travel s after the last step, m."""
        return self._s

    @property
    def velocity_mps(self) -> float:
        """ṡ = (s_{n+1} − s_n)/dt of the last step, m/s (0 while sticking)."""
        return self._v

    @property
    def phase(self) -> str:
        """Motion in the last step: 'apply' (ṡ > 0), 'release' (ṡ < 0) or 'stick'."""
        return self._phase

    def reset(self, travel_m: float = 0.0) -> None:
        """Start at rest (ṡ = 0, phase 'stick') at travel ``travel_m`` in [0, s_max] m."""
        s = float(travel_m)
        if not 0.0 <= s <= self._smax:
            raise ValueError(f"travel_m = {travel_m!r} outside [0, s_max = {self._smax:g}] m")
        self._s = s
        self._v = 0.0
        self._phase = "stick"
        self._ga = self._a_thr(s)
        self._gr = self._r_thr(s)

    # ----------------------------------------------------------------- step
    def step(self, force_N: float, dt_s: float) -> tuple[float, float]:
        """Advance by ``dt_s`` (s) under pad force ``force_N`` (N); return (s m, ṡ m/s)."""
        F = float(force_N)
        dt = float(dt_s)
        if not (dt > 0.0 and dt < math.inf) or F != F or F in (math.inf, -math.inf):
            raise ValueError(f"step needs finite force_N and dt_s > 0, got {force_N!r}, {dt_s!r}")
        s0 = self._s
        if F > self._ga and s0 < self._smax:
            s1 = self._solve(self._a_full, s0, F, dt, s0, self._smax, True, False)
        elif F < self._gr and s0 > 0.0:
            s1 = self._solve(self._r_full, s0, F, dt, 0.0, s0, False, True)
        else:
            self._v = 0.0
            self._phase = "stick"
            return s0, 0.0
        v = (s1 - s0) / dt
        self._s = s1
        self._v = v
        self._phase = "apply" if s1 > s0 else ("release" if s1 < s0 else "stick")
        if s1 != s0:
            self._ga = self._a_thr(s1)
            self._gr = self._r_thr(s1)
        return s1, v

    @staticmethod
    def _solve(full: Kernel, s0: float, F: float, dt: float, lo: float, hi: float,
               lo_known: bool, hi_known: bool) -> float:
        """Root of g(x) = d(x)(x − s0) + dt(G(x) − F) in [lo, hi] (end stop if none).

        ``lo_known``/``hi_known``: g(lo) < 0 / g(hi) > 0 is known; an end with
        unknown sign is an end stop (0 or s_max), returned if g keeps its sign there.
        """
        G, Gp, d, dp = full(s0)
        x = s0 - dt * (G - F) / (d + dt * Gp)     # linearized implicit step from s0
        applying = lo_known                         # apply: bracket [s0, s_max]
        if (x <= s0) if applying else (x >= s0):    # step below the travel resolution
            return s0
        for _ in range(_MAX_ITER):
            if x >= hi or x <= lo:                  # outside the bracket
                end = hi if x >= hi else lo
                if not (hi_known if x >= hi else lo_known):
                    G, Gp, d, dp = full(end)        # probe the end stop (s_max or 0)
                    g = d * (end - s0) + dt * (G - F)
                    if (g <= 0.0) if end == hi else (g >= 0.0):
                        return end                  # clamped at the end stop
                    if end == hi:
                        hi_known = True
                    else:
                        lo_known = True
                x = 0.5 * (lo + hi)
            G, Gp, d, dp = full(x)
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
    code = {"apply": 1, "release": -1, "stick": 0}
    ph = np.empty(f.size, dtype=np.int8)
    step = pf.step
    for k, fk in enumerate(f.tolist()):
        s[k], v[k] = step(fk, dt_s)
        ph[k] = code[pf._phase]
    return s, v, ph
