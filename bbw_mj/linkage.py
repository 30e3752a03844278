"""Closed-form geometry of the lever / inclined-cylinder linkage: the one copy of its equations.

Coordinates (x forward, z up) as in :mod:`bbw_mj.params.testbed`: the lever
turns about hinge O at the origin; a point at radius r on it sits at
r·(sin φ, −cos φ) (:func:`lever_point`: the rod eye E at r1, the pad at r2);
the cylinder mount is C = E(0) + l_c0·(cos α, −sin α) (:func:`mount`).  With
w = E − C, d = |w| the eye-to-eye length (the piston position is
s_k = d − (l_c0 − s_k0)) and E' = dE/dφ = (−E_z, E_x), E'' = −E, E·E' = 0
(:func:`terms`, :func:`third_derivative`):

    d'   = w·E'/d                       = J(φ) = ds_k/dφ
    d''  = (r1² − w·E − d'²)/d          = J'(φ)
    d''' = −d'·(1 + 3·d''/d)            = J''(φ)
    θ'   = (w_x·E'_z − w_z·E'_x)/d²     (swing rate of the cylinder axis, dθ/dφ)

Every function takes the math module ``m`` to compute with: :mod:`math` for
plain floats (the default) or :mod:`numpy` for arrays; both run the same
operations in the same order, only sin, cos and hypot are the module's own.
Effective mass, forces and the pedal ratio are built on these in
:mod:`bbw_mj.physics.kinematics`, the validity check of a geometry in
:func:`bbw_mj.params.testbed.check_linkage`.

Compiled code (numba cannot take a module as an argument from Python) uses the
same functions through :data:`SCALAR`, a module-like namespace numba resolves
as it resolves :mod:`math`: math's own sin and cos, and :func:`hypot`, CPython's
``math.hypot`` algorithm written out (numba's ``math.hypot`` is the C
library's, which rounds differently in about 0.3 % of inputs).
:func:`terms_scalar` (``terms`` with ``m = SCALAR``) and
:func:`third_derivative_scalar` are the compiled scalar specializations,
bit-identical to ``terms(…, math)``; the loop's float path calls them.
"""

from __future__ import annotations

import math
import sys
import types

from bbw_mj.jit import jit


def lever_point(phi, radius, m=math):
    """(x, z) of the point at ``radius`` from the hinge at pedal angle φ: radius·(sin φ, −cos φ)."""
    return radius * m.sin(phi), -radius * m.cos(phi)


def mount(r1, alpha, l_c0, m=math):
    """(x, z) of the cylinder mount C = E(0) + l_c0·(cos α, −sin α), m."""
    return l_c0 * m.cos(alpha), -r1 - l_c0 * m.sin(alpha)


def closed_length(l_c0, s_k0):
    """Eye-to-eye length at s_k = 0 (rod fully in), m."""
    return l_c0 - s_k0


def terms(phi, r1, cx, cz, m=math):
    """(d, d', d'', θ') at pedal angle φ for rod-eye radius r1 and mount C = (cx, cz).

    d in m, d' in m/rad, d'' in m/rad², θ' in rad/rad.
    """
    sp, cp = m.sin(phi), m.cos(phi)
    ex, ez = r1 * sp, -r1 * cp              # E = lever_point(φ, r1), inlined (hot path)
    dex, dez = -ez, ex                      # E'
    wx, wz = ex - cx, ez - cz
    d = m.hypot(wx, wz)
    d1 = (wx * dex + wz * dez) / d
    d2 = (r1 * r1 - (wx * ex + wz * ez) - d1 * d1) / d
    theta1 = (wx * dez - wz * dex) / (d * d)
    return d, d1, d2, theta1


def third_derivative(d, d1, d2):
    """d''' = −d'·(1 + 3·d''/d), m/rad³, from the values of :func:`terms`."""
    return -d1 * (1.0 + 3.0 * d2 / d)


# ------------------------------------------------------------------ compiled path

_T27 = 134217729.0                    # 2**27 + 1, Veltkamp's splitting constant
_DBL_MIN = 2.2250738585072014e-308    # smallest normal double


def _hypot_311(x, y):
    """CPython 3.11's math.hypot(x, y): Modules/mathmodule.c ``vector_norm`` for n = 2."""
    x = abs(x)
    y = abs(y)
    mx = y if y > x else x
    if math.isinf(x) or math.isinf(y):
        return math.inf
    if math.isnan(x) or math.isnan(y):
        return math.nan
    if mx == 0.0:
        return mx
    _, max_e = math.frexp(mx)
    csum = 1.0
    frac1 = 0.0
    if max_e < -1023:                 # subnormal max: divide by it instead of scaling
        v = x / mx
        v = v * v
        old = csum
        csum += v
        frac1 += (old - csum) + v
        v = y / mx
        v = v * v
        old = csum
        csum += v
        frac1 += (old - csum) + v
        return mx * math.sqrt(csum - 1.0 + frac1)
    scale = math.ldexp(1.0, -max_e)   # lossless scaling to [0.5, 1)
    frac2 = 0.0
    frac3 = 0.0
    for k in range(2):
        v = (x if k == 0 else y) * scale
        t = v * _T27                  # Veltkamp split v = hi + lo: the square exactly
        hi = t - (t - v)
        lo = v - hi
        v = hi * hi
        old = csum
        csum += v
        frac1 += (old - csum) + v
        v = 2.0 * hi * lo
        old = csum
        csum += v
        frac2 += (old - csum) + v
        frac3 += lo * lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2 + frac3))
    t = h * _T27                      # differential correction of the square root
    hi = t - (t - h)
    lo = h - hi
    v = -hi * hi
    old = csum
    csum += v
    frac1 += (old - csum) + v
    v = -2.0 * hi * lo
    old = csum
    csum += v
    frac2 += (old - csum) + v
    v = -lo * lo
    old = csum
    csum += v
    frac3 += (old - csum) + v
    v = csum - 1.0 + (frac1 + frac2 + frac3)
    return (h + v / (2.0 * h)) / scale


def _product_error(a, b, p):
    """a·b − p exactly for p = fl(a·b) (Dekker's product; what fma(a, b, −p) gives)."""
    t = a * _T27
    ah = t - (t - a)
    al = a - ah
    t = b * _T27
    bh = t - (t - b)
    bl = b - bh
    return ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _hypot_312(x, y):
    """CPython >= 3.12's math.hypot(x, y): ``vector_norm`` with an exact product, n = 2."""
    x = abs(x)
    y = abs(y)
    mx = y if y > x else x
    if math.isinf(x) or math.isinf(y):
        return math.inf
    if math.isnan(x) or math.isnan(y):
        return math.nan
    if mx == 0.0:
        return mx
    _, max_e = math.frexp(mx)
    outer = 1.0
    if max_e < -1023:                 # subnormal max: lift to normals by 1/DBL_MIN first
        x = x / _DBL_MIN
        y = y / _DBL_MIN
        mx = mx / _DBL_MIN
        outer = _DBL_MIN
        _, max_e = math.frexp(mx)
    scale = math.ldexp(1.0, -max_e)
    csum = 1.0
    frac1 = 0.0
    frac2 = 0.0
    for k in range(2):
        v = (x if k == 0 else y) * scale
        p = v * v
        frac1 += _product_error(v, v, p)
        s = csum + p
        frac2 += (csum - s) + p
        csum = s
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    p = -h * h
    frac1 += _product_error(-h, h, p)
    s = csum + p
    frac2 += (csum - s) + p
    csum = s
    v = csum - 1.0 + (frac1 + frac2)
    h += v / (2.0 * h)
    return outer * (h / scale)


#: math.hypot(x, y) as this CPython computes it (3.11's algorithm, or 3.12's and
#: later), in plain float operations: callable from Python and compiled.
hypot = _hypot_311 if sys.version_info < (3, 12) else _hypot_312
if hypot is _hypot_312:
    _product_error = jit(_product_error)     # called by the compiled _hypot_312

#: The math namespace of compiled code: math's sin and cos, :func:`hypot` compiled.
SCALAR = types.ModuleType("bbw_mj.linkage.SCALAR")
SCALAR.sin = math.sin
SCALAR.cos = math.cos
SCALAR.hypot = jit(hypot)

_terms_jit = jit(terms)

#: :func:`third_derivative`, compiled (callable from compiled code).
third_derivative_scalar = jit(third_derivative)


@jit
def terms_scalar(phi, r1, cx, cz):
    """:func:`terms` of a float φ with ``m = SCALAR``, compiled: (d, d', d'', θ')."""
    return _terms_jit(phi, r1, cx, cz, SCALAR)
