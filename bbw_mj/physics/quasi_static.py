"""Quasi-static plant: what a given pad motion needs from the hydraulics, sample by sample.

:func:`quasi_static_plant` takes arrays of the desired pad motion (travel and
its first two time derivatives) and of the driver's force and returns the
hydraulic force the piston needs, the valve command that makes it and the
chamber pressures and flows, without simulating: rigid bodies (the exact
kinematics and effective mass of :mod:`bbw_mj.physics.kinematics`), the seal
friction of eq. (3) (:func:`bbw_mj.physics.hydraulics.seal_friction`,
smoothed over :data:`FRICTION_EPSILON_MPS`), incompressible oil and the steady
turbulent valve law of eq. (7) inverted in closed form.  Where the valve
cannot make the force the sample is marked unreachable.  The desired motion
itself (eq. 1 and the reference filter) comes from the feel layer:
:mod:`bbw_mj.studies.sweep.quasi_static` composes the two for the sweeps.
"""

from __future__ import annotations

import numpy as np

from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.hydraulics import rest_pressures, seal_friction
from bbw_mj.physics.kinematics import LeverKinematics

#: Piston speed below which the quasi-static valve counts as closed, m/s.
QS_DEADBAND_MPS = 1e-6


#: Velocity scale ε of the smoothed Coulomb friction b_f·tanh(ṡ/ε), m/s (the
#: feedback-linearizing controller's default ``tanh_velocity``).
FRICTION_EPSILON_MPS = 2e-3


def release_branch(v: np.ndarray, deadband: float = QS_DEADBAND_MPS) -> np.ndarray:
    """True where the valve is on its release branch (U > 0): sign of the last
    piston speed beyond ±deadband, forward-filled; False before any motion."""
    sign = np.where(v > deadband, 1, np.where(v < -deadband, -1, 0))
    idx = np.where(sign != 0, np.arange(len(v)), -1)
    last = np.maximum.accumulate(idx)
    filled = np.where(last >= 0, sign[np.maximum(last, 0)], -1)
    return filled > 0


def quasi_static_plant(testbed: Testbed, force, travel, travel_rate,
                       travel_accel) -> dict[str, np.ndarray]:
    """Hydraulic force, valve command, pressures and flows along a desired pad motion (SI).

    ``force`` is the driver's pad force (N), ``travel``, ``travel_rate`` and
    ``travel_accel`` the pad travel s = r2·φ and its time derivatives (m, m/s,
    m/s²), arrays of one length.  Mapped to the piston by the exact kinematics,
    the hydraulic force is F_h = p1·A1 − p2·A2 = m·s̈ + ½·m'·ṡ² + F_f(ṡ) − F_k
    (rigid bodies, F_f = a_f·ṡ + b_f·tanh(ṡ/ε), F_k the transferred pad force).
    With incompressible oil the chamber flows are Q1 = A1·ṡ, Q2 = −A2·ṡ, and the
    valve (turbulent lands, eq. 7) gives in closed form, on the release branch
    (U > 0) and the apply branch (U < 0):

        release: (k·U)² = (A1³ + A2³)·ṡ² / (A1·p_S − A2·p0 − F_h),
                 p1 = p_S − (A1·ṡ/kU)²,  p2 = p0 + (A2·ṡ/kU)²;
        apply:   (k·U)² = (A1³ + A2³)·ṡ² / (F_h − A1·p0 + A2·p_S),
                 p1 = p0 + (A1·ṡ/kU)²,   p2 = p_S − (A2·ṡ/kU)².

    A non-positive denominator means the valve cannot make the force: |U| = ∞ and
    the pressures are NaN ('reachable' False).  The branch is the sign of ṡ
    (:func:`release_branch`); while |ṡ| < :data:`QS_DEADBAND_MPS` the valve is
    closed and the chambers keep the branch of the last motion; before any
    motion they hold the simulation's rest state (p2 = (p_S + p0)/2, p1 from the
    force balance, U = 0).  Pressures are floored at the vapour pressure.

    Keys: s_k, v_k (piston, m, m/s), F_h (N), valve (required U, signed), p1, p2
    (Pa), q1, q2 (m³/s into each chamber), reachable (bool).
    """
    g, cyl, fl = testbed.geometry, testbed.cylinder, testbed.fluid
    kin = LeverKinematics.from_testbed(testbed)
    phi = travel / g.r2
    s_k, v, a, _ = kin.piston_derivatives(phi, travel_rate / g.r2, travel_accel / g.r2, 0.0)
    m, m_s, _ = kin.effective_mass_derivatives(phi)
    F_k = kin.transferred_force(force, phi)
    F_f = seal_friction(v, testbed.friction, epsilon=FRICTION_EPSILON_MPS)
    F_h = m * a + 0.5 * m_s * v ** 2 + F_f - F_k
    A1, A2 = cyl.A1, cyl.A2
    pS, p0 = fl.p_supply, fl.p_tank
    k = testbed.valve.flow_coefficient
    cubes = A1 ** 3 + A2 ** 3
    release = release_branch(v, QS_DEADBAND_MPS)
    den = np.where(release, A1 * pS - A2 * p0 - F_h, F_h - A1 * p0 + A2 * pS)
    reachable = den > 0.0
    safe = np.where(reachable, den, 1.0)
    u_abs = np.where(reachable, np.abs(v) * np.sqrt(cubes / safe) / k, np.inf)
    dp1, dp2 = A1 ** 2 * safe / cubes, A2 ** 2 * safe / cubes    # (A·ṡ/kU)²
    p1 = np.where(release, pS - dp1, p0 + dp1)
    p2 = np.where(release, p0 + dp2, pS - dp2)
    still = ~np.maximum.accumulate(np.abs(v) > QS_DEADBAND_MPS)   # before any motion
    p1_rest, p2_rest = rest_pressures(cyl, fl, rod_force=-F_h)
    p1 = np.where(still, p1_rest, p1)
    p2 = np.where(still, p2_rest, p2)
    u_abs = np.where(still, 0.0, u_abs)
    reachable = reachable | still
    p1 = np.where(reachable, np.maximum(p1, fl.p_vapour), np.nan)
    p2 = np.where(reachable, np.maximum(p2, fl.p_vapour), np.nan)
    return {"s_k": s_k, "v_k": v, "F_h": F_h, "valve": np.where(release, u_abs, -u_abs),
            "p1": p1, "p2": p2, "q1": A1 * v, "q2": -A2 * v, "reachable": reachable}
