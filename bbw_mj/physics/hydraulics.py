"""Pure hydraulic equations of the testbed (no mujoco import): eqs. (3)–(7).

Every function works on floats (fast, for the per-step plant and controller)
and on numpy arrays (for analysis), using only arithmetic operators.  SI units:
Pa, m, m², m³, m³/s, N.

Corrected forms used (docs/hydraulics.md):

* eq. (7) with U ≤ 0: Q1 = U·αC_m·√(p1 − p0) (chamber 1 to tank, Q1 < 0) and
  Q2 = −U·αC_m·√(p_S − p2) (supply to chamber 2, Q2 > 0); the paper's signs
  would fill chamber 1 for both signs of U.
* the √ is sign-preserving (reverse flow when a chamber is above supply or
  below tank) with a laminar transition Q = k·Δp/(Δp² + p_cr²)^¼.
* the valve is written as four lands with an optional underlap u:
  openings P→A = (U + u)⁺, A→T = (u − U)⁺, P→B = (u − U)⁺, B→T = (U + u)⁺;
  u = 0 gives eq. (7) exactly.
"""

from __future__ import annotations

import math

import numpy as np

from bbw_mj.params.testbed import Cylinder, Fluid, SealFriction, Valve


def positive_part(x):
    """max(x, 0) for floats and arrays."""
    return (x + abs(x)) * 0.5


def orifice(dp, p_cr):
    """Signed turbulent orifice law with laminar transition, √Pa:
    g(Δp) = Δp/(Δp² + p_cr²)^¼  (→ sign(Δp)·√|Δp| for |Δp| ≫ p_cr)."""
    return dp / (dp * dp + p_cr * p_cr) ** 0.25


def orifice_slope(dp, p_cr):
    """dg/dΔp, 1/√Pa (finite at Δp = 0: 1/√p_cr)."""
    r = dp * dp + p_cr * p_cr
    return (0.5 * dp * dp + p_cr * p_cr) / r ** 1.25


def land_openings(x, underlap):
    """Normalized openings (P→A, A→T, P→B, B→T) of the 4 lands for spool position x."""
    fwd = positive_part(x + underlap)
    back = positive_part(underlap - x)
    return fwd, back, back, fwd


def valve_flows(x, p1, p2, valve: Valve, fluid: Fluid):
    """(Q1, Q2) from the valve into chambers 1 and 2, m³/s, eq. (7) corrected."""
    k, pc = valve.flow_coefficient, valve.p_transition
    pa, at, pb, bt = land_openings(x, valve.underlap)
    q1 = k * (pa * orifice(fluid.p_supply - p1, pc) - at * orifice(p1 - fluid.p_tank, pc))
    q2 = k * (pb * orifice(fluid.p_supply - p2, pc) - bt * orifice(p2 - fluid.p_tank, pc))
    return q1, q2


def valve_flow_slopes(x, p1, p2, valve: Valve, fluid: Fluid):
    """(∂Q1/∂p1, ∂Q2/∂p2), m³/(s·Pa), both ≤ 0."""
    k, pc = valve.flow_coefficient, valve.p_transition
    pa, at, pb, bt = land_openings(x, valve.underlap)
    d1 = -k * (pa * orifice_slope(fluid.p_supply - p1, pc) + at * orifice_slope(p1 - fluid.p_tank, pc))
    d2 = -k * (pb * orifice_slope(fluid.p_supply - p2, pc) + bt * orifice_slope(p2 - fluid.p_tank, pc))
    return d1, d2


def chamber_volumes(s_k, cyl: Cylinder):
    """(V1, V2) = (A1·(L0 + s_k), A2·(L + L0 − s_k)), m³ (eq. 6)."""
    return (cyl.A1 * (cyl.dead_length + s_k),
            cyl.A2 * (cyl.stroke + cyl.dead_length - s_k))


def bulk_modulus(p, fluid: Fluid):
    """Effective bulk modulus at pressure p, Pa.

    With entrained air fraction a at p_atm (polytropic exponent n), per unit
    liquid volume: 1/E = 1/E_oil + a·(p_atm/p)^(1/n)/(n·p).  a = 0 gives the
    paper's constant 1/β.
    """
    if fluid.air_fraction == 0.0:
        return fluid.bulk_modulus + 0.0 * p
    n = fluid.polytropic_exponent
    p = np.maximum(p, fluid.p_vapour + 1.0) if isinstance(p, np.ndarray) else max(p, fluid.p_vapour + 1.0)
    air = fluid.air_fraction * (fluid.p_atm / p) ** (1.0 / n) / (n * p)
    return 1.0 / (1.0 / fluid.bulk_modulus + air)


def leakage_flow(p1, p2, friction: SealFriction):
    """Internal piston leakage chamber 1 → 2, m³/s (laminar)."""
    return friction.leakage * (p1 - p2)


def pressure_rates(s_k, v_k, p1, p2, q1, q2, cyl: Cylinder, fluid: Fluid,
                   friction: SealFriction):
    """(ṗ1, ṗ2), Pa/s, eq. (6) with dead volumes and internal leakage:
    ṗ1 = E(p1)/V1·(Q1 − Q_L − A1·ṡ_k),  ṗ2 = E(p2)/V2·(Q2 + Q_L + A2·ṡ_k)."""
    v1, v2 = chamber_volumes(s_k, cyl)
    ql = leakage_flow(p1, p2, friction)
    return (bulk_modulus(p1, fluid) / v1 * (q1 - ql - cyl.A1 * v_k),
            bulk_modulus(p2, fluid) / v2 * (q2 + ql + cyl.A2 * v_k))


def piston_force(p1, p2, cyl: Cylinder):
    """Hydraulic force on the piston along +s_k, N: p1·A1 − p2·A2 (eq. 2)."""
    return p1 * cyl.A1 - p2 * cyl.A2


def seal_friction(v_k, friction: SealFriction, epsilon=None):
    """Seal friction F_f, N, eq. (3): a_f·v + b_f·sign(v), or b_f·tanh(v/ε) if ε is given."""
    if epsilon is None:
        sgn = np.sign(v_k) if isinstance(v_k, np.ndarray) else math.copysign(1.0, v_k) * (v_k != 0)
        return friction.viscous * v_k + friction.coulomb * sgn
    t = np.tanh(v_k / epsilon) if isinstance(v_k, np.ndarray) else math.tanh(v_k / epsilon)
    return friction.viscous * v_k + friction.coulomb * t


def hydraulic_stiffness(s_k, p1, p2, cyl: Cylinder, fluid: Fluid):
    """Oil-column stiffness A1²·E/V1 + A2²·E/V2, N/m (valve closed)."""
    v1, v2 = chamber_volumes(s_k, cyl)
    return (cyl.A1 ** 2 * bulk_modulus(p1, fluid) / v1
            + cyl.A2 ** 2 * bulk_modulus(p2, fluid) / v2)


def hydraulic_frequency(s_k, p1, p2, mass, cyl: Cylinder, fluid: Fluid):
    """Natural frequency ω_h = √(stiffness / m), rad/s."""
    return (hydraulic_stiffness(s_k, p1, p2, cyl, fluid) / mass) ** 0.5


def rest_pressures(cyl: Cylinder, fluid: Fluid, rod_force: float = 0.0):
    """Chamber pressures at rest, Pa: p2 at mid supply, p1 from the force balance
    p1·A1 − p2·A2 = −rod_force (rod_force along +s_k, e.g. F_k)."""
    p2 = 0.5 * (fluid.p_supply + fluid.p_tank)
    p1 = (p2 * cyl.A2 - rod_force) / cyl.A1
    return p1, p2


def chamber_inflow(p, k, p_cr, open_in, open_out, p_supply, p_tank, leak, extra):
    """Net flow into one chamber at pressure p, m³/s: valve lands
    k·(open_in·g(p_S − p) − open_out·g(p − p_0)), minus leak·p, plus ``extra``
    (the pressure-independent rest: leakage from the other chamber and piston
    displacement)."""
    return (k * (open_in * orifice(p_supply - p, p_cr) - open_out * orifice(p - p_tank, p_cr))
            - leak * p + extra)


def chamber_inflow_slope(p, k, p_cr, open_in, open_out, p_supply, p_tank, leak):
    """∂(chamber_inflow)/∂p, m³/(s·Pa), always ≤ 0."""
    return (-k * (open_in * orifice_slope(p_supply - p, p_cr)
                  + open_out * orifice_slope(p - p_tank, p_cr)) - leak)


def spool_step(x, xd, u, a00, a01, a10, a11, b0, b1):
    """One exact zero-order-hold step of the spool (position x, rate ẋ) under command u.

    (a.., b..) is the discretized ẍ + 2ζω·ẋ + ω²·x = ω²·u; the spool stops at ±1.
    Scalar floats (shared by the Python and the compiled plant callbacks).
    """
    xn = a00 * x + a01 * xd + b0 * u
    xdn = a10 * x + a11 * xd + b1 * u
    if xn > 1.0 or xn < -1.0:          # spool against its stop
        xn = 1.0 if xn > 1.0 else -1.0
        xdn = 0.0
    return xn, xdn


def land_flows(fwd, back, p1, p2, k, p_cr, p_supply, p_tank):
    """(Q1, Q2), m³/s, for land openings fwd = P→A = B→T and back = A→T = P→B.

    The scalar form of :func:`valve_flows` with the orifice inlined (shared by the
    Python and the compiled plant callbacks, so both round identically).
    """
    pc2 = p_cr * p_cr
    y = p_supply - p1
    g_in = y / (y * y + pc2) ** 0.25
    y = p1 - p_tank
    g_out = y / (y * y + pc2) ** 0.25
    q1 = k * (fwd * g_in - back * g_out)
    y = p_supply - p2
    g_in = y / (y * y + pc2) ** 0.25
    y = p2 - p_tank
    g_out = y / (y * y + pc2) ** 0.25
    q2 = k * (back * g_in - fwd * g_out)
    return q1, q2


def implicit_chamber_pressure(p, dt, gain, k, p_cr, open_in, open_out, p_supply, p_tank,
                              leak, extra, p_floor, tol=1e-6, max_iter=40, theta=1.0):
    """One θ-method step p' = p + dt·gain·((1−θ)·q(p) + θ·q(p')) of a chamber pressure, Pa.

    θ = 1 is implicit Euler, θ = ½ the trapezoidal rule (second order).  q is
    :func:`chamber_inflow`, strictly decreasing in p, and gain = E/V (Pa/m³);
    with p_s = p + (1−θ)·dt·gain·q(p), h(p') = p' − p_s − θ·dt·gain·q(p') is
    strictly increasing: the root is unique and bracketed by p_s and the
    explicit estimate p_s + θ·dt·gain·q(p_s).  Safeguarded Newton; p' is floored
    at p_floor (cavitation).  A-stable for θ ≥ ½ (L-stable for θ = 1): the
    oil column's stiff orifice time constant (a few µs when a chamber nears
    supply or tank pressure) never limits the step.

    This runs twice per physics step, so :func:`chamber_inflow` and
    :func:`chamber_inflow_slope` are inlined here (scalar floats only);
    ``tests/test_hydraulics.py`` checks the two agree.
    """
    c = dt * gain
    pc2 = p_cr * p_cr
    kin, kout = k * open_in, k * open_out

    def q_dq(x):
        q = extra - leak * x
        dq = -leak
        if kin:
            y = p_supply - x
            r = y * y + pc2
            r4 = r ** 0.25
            q += kin * y / r4
            dq -= kin * (0.5 * y * y + pc2) / (r * r4)
        if kout:
            y = x - p_tank
            r = y * y + pc2
            r4 = r ** 0.25
            q -= kout * y / r4
            dq -= kout * (0.5 * y * y + pc2) / (r * r4)
        return q, dq

    if theta != 1.0:
        q_p, _ = q_dq(p)
        p = p + (1.0 - theta) * c * q_p
        c = theta * c
    q0, dq0 = q_dq(p)
    explicit = p + c * q0
    lo, hi = (p, explicit) if explicit >= p else (explicit, p)
    x = p + c * q0 / (1.0 - c * dq0)
    if not lo <= x <= hi:
        x = 0.5 * (lo + hi)
    for _ in range(max_iter):
        q, dq = q_dq(x)
        h = x - p - c * q
        if h > 0.0:
            hi = x
        else:
            lo = x
        x_new = x - h / (1.0 - c * dq)
        if not lo <= x_new <= hi:
            x_new = 0.5 * (lo + hi)
        done = abs(x_new - x) <= tol
        x = x_new
        if done:
            break
    return x if x > p_floor else p_floor
