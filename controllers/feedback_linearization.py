"""Feedback-linearizing tracking controller, eqs. (8)–(18), errata corrected.

Derivation (docs/control.md).  In the piston coordinate s_k, with the
position-dependent effective mass m(s_k) (Lagrange; the paper's eq. 2 omits the
velocity term):

    m·s̈ + ½·m'·ṡ² = F,   F = p1·A1 − p2·A2 − F_f(ṡ) + F_k(φ)            (2')
    m·s⃛ = Ḟ − 2·m'·ṡ·s̈ − ½·m''·ṡ³                                      (8')

(the paper's eq. 8 drops the ṁ terms).  With eq. (6),
A1·ṗ1 − A2·ṗ2 = U·G_±(p1, p2, s_k) − K_h(s_k)·ṡ, where K_h = A1²E/V1 + A2²E/V2
and, with the corrected eq. (7),

    G₊ = k·(A1E/V1·g(p_S − p1) + A2E/V2·g(p2 − p0))      for U > 0
    G₋ = k·(A1E/V1·g(p1 − p0) + A2E/V2·g(p_S − p2))      for U ≤ 0

so the inverse system (eqs. 10, 11) is U = N/G₊ if N > 0 else N/G₋ with

    N = m·v + 2·m'·ṡ·s̈ + ½·m''·ṡ³ + Ḟ_f − Ḟ_k + K_h·ṡ,

both denominators positive: the branch is the sign of N (eq. 11 has no leading
minus).  v is the tracking law (17) with the gains of the pole assignment (16)
for the third-order error equation e⃛ + K2·ë + K1·ė + K0·e = 0 (eq. 14 with its
derivative marks restored), e = s_kd − s_k.  Ḟ_f follows eq. (18) with
1 − tanh²: a_f·s̈ + b_f/ε·(1 − tanh²(ṡ_kd/ε))·s̈_kd.

Estimation (no access to the simulator's state): s_k = s_k(φ_measured) by the
exact kinematics, ṡ_k from a filtered differentiation of it — a third-order
observer of (s_k, ṡ_k, d) driven by the model acceleration
s̈ = (F − ½m'ṡ²)/m + d computed from the measured pressures and pad force,
where d is a slowly varying unmodelled acceleration (seal sticking, parameter
error) — and Ḟ_p from a 2nd-order derivative filter.  The strain gauge sits
between pad and lever, so the model mass behind it excludes the pad:
I_lever = I_pedal − m_pad·r2².
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from bbw_mj.errors import ParameterError
from bbw_mj.params.fields import check_fields, option, quantity
from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.filters import DerivativeFilter
from bbw_mj.physics.hydraulics import bulk_modulus, orifice
from bbw_mj.physics.kinematics import LeverKinematics
from bbw_mj.signals import Command, Measurement, Reference
from controllers.base import saturate


@dataclass(frozen=True)
class FeedbackLinearizationConfig:
    """Tuning of the feedback-linearizing controller (SI)."""

    pole_1: float = quantity("rad/s", "error-dynamics pole P1 (eq. 16), real, negative",
                             lt=0.0, ge=-1e5, default=-2 * math.pi * 40.0)
    pole_2: float = quantity("rad/s", "pole P2", lt=0.0, ge=-1e5, default=-2 * math.pi * 40.0)
    pole_3: float = quantity("rad/s", "pole P3", lt=0.0, ge=-1e5, default=-2 * math.pi * 40.0)
    tanh_velocity: float = quantity("m/s", "ε of the Coulomb friction model b_f·tanh(ṡ/ε) (eq. 18)",
                                    gt=0.0, le=1.0, default=2e-3)
    observer_bandwidth_hz: float = quantity(
        "Hz", "bandwidth of the (position, velocity, disturbance) observer (triple pole)",
        gt=0.0, le=5000.0, default=600.0)
    force_filter_hz: float = quantity("Hz", "2nd-order filter of the pad force for dF_p/dt",
                                      gt=0.0, le=5000.0, default=200.0)
    mass_model: str = option("'exact' (swing of the barrel included) or 'paper' "
                             "(m_piston + I_pedal/J²)", default="exact",
                             choices=("exact", "paper"))
    hold_compensation: bool = option(
        "invert the model at the state predicted T/2 ahead: the held command's mean "
        "action time (docs/control.md)", default=True)
    valve_lag_compensation: bool = option(
        "also predict over the valve's lag `valve_lag` (docs/control.md)", default=False)
    valve_lag: float = quantity("s", "valve delay assumed by the compensation: the spool's "
                                "low-frequency group delay 2ζ/ω (see valve_lag_of)", ge=0.0,
                                le=0.1, default=0.0)

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def gains(self) -> tuple[float, float, float]:
        """(K0, K1, K2) of s³ + K2·s² + K1·s + K0 = Π(s − P_i), eq. (16)."""
        c = np.polynomial.polynomial.polyfromroots([self.pole_1, self.pole_2, self.pole_3])
        return float(c[0]), float(c[1]), float(c[2])


def valve_lag_of(spool_frequency_hz: float, spool_damping: float) -> float:
    """Low-frequency group delay 2ζ/ω_s of a 2nd-order spool, s (ω ≪ ω_s: G ≈ e^(−s·2ζ/ω_s))."""
    return 2.0 * spool_damping / (2.0 * math.pi * spool_frequency_hz)


def valve_compensation_options(valve) -> dict:
    """Controller options for a plant valve with known spool dynamics: compensate its
    delay 2ζ/ω_s (docs/control.md); no options for the ideal valve."""
    if not valve.spool_dynamics:
        return {}
    return {"valve_lag_compensation": True,
            "valve_lag": valve_lag_of(valve.spool_frequency, valve.spool_damping)}


def observer_gains(T: float, bandwidth_hz: float) -> tuple[float, float, float]:
    """Gains L of the current-estimator x̂ = x̄ + L·(s − x̄₀) for x = (s, ṡ, d).

    x̄ = A·x̂_prev + B·a (double integrator with a constant disturbance, period
    T); the estimation error evolves with (I − L·C)·A, whose eigenvalues are all
    placed at z = exp(−2π·bandwidth·T) (Ackermann's formula on (Aᵀ, (C·A)ᵀ)).
    """
    A = np.array([[1.0, T, 0.5 * T * T], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    z = math.exp(-2 * math.pi * bandwidth_hz * T)
    coeffs = np.poly([z, z, z])                       # desired characteristic polynomial
    phi = sum(c * np.linalg.matrix_power(A, 3 - i) for i, c in enumerate(coeffs))
    CA = C @ A
    O = np.vstack([CA, CA @ A, CA @ A @ A])
    L = phi @ np.linalg.solve(O, np.array([0.0, 0.0, 1.0]))   # eig(A − L·C·A) = z
    return float(L[0]), float(L[1]), float(L[2])


class FeedbackLinearizingController:
    """Eqs. (8)–(18) with the errata corrected; holds its own testbed model."""

    name = "feedback-linearization"

    def __init__(self, model: Testbed, period: float,
                 config: FeedbackLinearizationConfig | None = None):
        self.model = model
        self.period = float(period)
        self.config = config or FeedbackLinearizationConfig()
        if not self.period > 0:
            raise ParameterError("period", period, "> 0 s")
        # Mass behind the strain gauge: the pad's share of I_pedal is outboard of it.
        kin = LeverKinematics.from_testbed(model)
        self.kin = dataclasses.replace(
            kin, I_pedal=model.inertia.I_pedal - model.inertia.pad_mass * model.geometry.r2 ** 2)
        c, f, v, fr = model.cylinder, model.fluid, model.valve, model.friction
        self._A1, self._A2 = c.A1, c.A2
        self._L, self._L0 = c.stroke, c.dead_length
        self._k, self._pcr = v.flow_coefficient, v.p_transition
        self._ps, self._pt = f.p_supply, f.p_tank
        self._fluid = f
        self._af, self._bf, self._leak = fr.viscous, fr.coulomb, fr.leakage
        self._eps = self.config.tanh_velocity
        self._K0, self._K1, self._K2 = self.config.gains
        T = self.period
        self._obs_gain = observer_gains(T, self.config.observer_bandwidth_hz)
        self.force_filter = DerivativeFilter(self.config.force_filter_hz, T)
        self._paper_mass = self.config.mass_model == "paper"
        self._tau_total = ((0.5 * self.period if self.config.hold_compensation else 0.0)
                           + (self.config.valve_lag if self.config.valve_lag_compensation else 0.0))
        self._s_hat = self._v_hat = self._a_hat = self._d_hat = self._a_model = 0.0
        self._mass_phi, self._mass_terms = math.nan, (math.nan,) * 3

    # -- model pieces ---------------------------------------------------------
    def mass_terms(self, phi: float) -> tuple[float, float, float]:
        """(m, dm/ds_k, d²m/ds_k²) of the controller's model (the last φ's are kept)."""
        if phi == self._mass_phi:
            return self._mass_terms
        self._mass_phi, self._mass_terms = phi, self._mass_terms_at(phi)
        return self._mass_terms

    def _mass_terms_at(self, phi: float) -> tuple[float, float, float]:
        kin = self.kin
        if self._paper_mass:
            h = 1e-5
            f = kin.effective_mass_paper
            m0, mp, mm = f(phi), f(phi + h), f(phi - h)
            J, J1, _ = kin.jacobian_derivatives(phi)
            m_phi, m_pp = (mp - mm) / (2 * h), (mp - 2 * m0 + mm) / h ** 2
            m_s = m_phi / J
            return float(m0), float(m_s), float((m_pp - m_s * J1) / J ** 2)
        m, m_s, m_ss = kin.effective_mass_derivatives(phi)
        return float(m), float(m_s), float(m_ss)

    def acceleration(self, phi, v, p1, p2, pad_force, m, m_s) -> float:
        """Model acceleration s̈_k from eq. (2'), m/s²."""
        J = float(self.kin.jacobian(phi))
        fric = self._af * v + self._bf * math.tanh(v / self._eps)
        force = p1 * self._A1 - p2 * self._A2 - fric + pad_force * self.kin.r2 / J
        return (force - 0.5 * m_s * v * v) / m

    def inverse(self, phi, s, v, a, p1, p2, pad_force, pad_force_rate, jerk, ref_v, ref_a):
        """Valve command U (unsaturated) that makes s⃛_k = ``jerk`` (eqs. 9–12, corrected).

        Returns (U, N, branch, terms) with the named intermediate terms.
        """
        kin = self.kin
        m, m_s, m_ss = self.mass_terms(phi)
        J, J1, _ = kin.jacobian_derivatives(phi)
        J, J1 = float(J), float(J1)
        r2 = kin.r2
        phi_dot = v / J
        dFk = r2 * (pad_force_rate / J - pad_force * J1 * phi_dot / (J * J))
        th = math.tanh(ref_v / self._eps)
        dFf = self._af * a + self._bf / self._eps * (1.0 - th * th) * ref_a     # eq. (18)
        A1, A2 = self._A1, self._A2
        V1 = A1 * (self._L0 + s)
        V2 = A2 * (self._L + self._L0 - s)
        E1 = bulk_modulus(p1, self._fluid)
        E2 = bulk_modulus(p2, self._fluid)
        c1, c2 = A1 * E1 / V1, A2 * E2 / V2
        K_h = A1 * c1 + A2 * c2
        q_leak = self._leak * (p1 - p2)
        N = (m * jerk + 2.0 * m_s * v * a + 0.5 * m_ss * v ** 3 + dFf - dFk
             + K_h * v + (c1 + c2) * q_leak)
        k, pc = self._k, self._pcr
        if N > 0.0:
            G = k * (c1 * orifice(self._ps - p1, pc) + c2 * orifice(p2 - self._pt, pc))
            branch = 1
        else:
            G = k * (c1 * orifice(p1 - self._pt, pc) + c2 * orifice(self._ps - p2, pc))
            branch = -1
        U = N / G if G > 0.0 else 0.0
        # Logged names (docs/logs.md): lower case, as ros2msg field names must be.
        return U, N, branch, {"mass": m, "mass_ds": m_s, "hydraulic_stiffness": K_h,
                              "friction_force_rate": dFf, "pad_force_term_rate": dFk,
                              "valve_gain": G}

    # -- protocol -------------------------------------------------------------
    def reset(self, meas: Measurement, ref: Reference) -> None:
        phi = meas.pedal_angle
        self._s_hat = float(self.kin.piston_position(phi))
        self._v_hat = 0.0
        m, m_s, _ = self.mass_terms(phi)
        self._a_model = self.acceleration(phi, 0.0, meas.p1, meas.p2, meas.pad_force, m, m_s)
        self._d_hat = -self._a_model   # at rest: whatever holds the piston still
        self._a_hat = 0.0
        self.force_filter.reset(meas.pad_force)

    def update(self, meas: Measurement, ref: Reference) -> Command:
        T = self.period
        phi = meas.pedal_angle
        s_meas = float(self.kin.piston_position(phi))
        # Observer: predict with the last acceleration (model + disturbance),
        # correct with s_meas.
        a_prev = self._a_model + self._d_hat
        s_pred = self._s_hat + T * self._v_hat + 0.5 * T * T * a_prev
        v_pred = self._v_hat + T * a_prev
        r = s_meas - s_pred
        l1, l2, l3 = self._obs_gain
        s_hat = s_pred + l1 * r
        v_hat = v_pred + l2 * r
        d_hat = self._d_hat + l3 * r
        F, dF = self.force_filter.step(meas.pad_force)
        m, m_s, _ = self.mass_terms(phi)
        a_model = self.acceleration(phi, v_hat, meas.p1, meas.p2, meas.pad_force, m, m_s)
        a_hat = a_model + d_hat
        sd, vd, ad, jd = ref.piston
        e0, e1, e2 = sd - s_hat, vd - v_hat, ad - a_hat
        v_cmd = jd + self._K2 * e2 + self._K1 * e1 + self._K0 * e0                  # eq. (17)
        # Sample-and-hold (and valve lag) compensation: the held command acts on
        # average τ = T/2 (+ the valve's lag) after the sample, while the oil
        # spring K_h·ṡ keeps changing with the motion; invert the model at the
        # state predicted τ ahead (docs/control.md).
        tau = self._tau_total
        s_eff = s_hat + tau * v_hat + 0.5 * tau * tau * a_hat
        v_eff = v_hat + tau * a_hat + 0.5 * tau * tau * v_cmd
        a_eff = a_hat + tau * v_cmd
        U, N, branch, terms = self.inverse(phi, s_eff, v_eff, a_eff, meas.p1, meas.p2,
                                           meas.pad_force, dF, v_cmd, vd, ad)
        u = saturate(U)
        self._s_hat, self._v_hat, self._a_hat = s_hat, v_hat, a_hat
        self._d_hat, self._a_model = d_hat, a_model
        terms.update({"jerk_command": v_cmd, "valve_numerator": N, "branch": branch,
                      "s_hat": s_hat, "v_hat": v_hat, "a_hat": a_hat, "d_hat": d_hat,
                      "force_rate": dF})
        return Command(u, U, terms)
