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
plain floats (the simulation loop's fast path, the default) or :mod:`numpy` for
arrays; both run the same operations in the same order, only sin, cos and hypot
are the module's own.  Effective mass, forces and the pedal ratio are built on
these in :mod:`bbw_mj.physics.kinematics`, the validity check of a geometry in
:func:`bbw_mj.params.testbed.check_linkage`.
"""

from __future__ import annotations

import math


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
