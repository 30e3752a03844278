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

Compiled (:mod:`bbw_mj.jit`): the per-sample law is :func:`fl_reset` /
:func:`fl_update` on a read-only ``params`` array (:func:`fl_params`: the
controller model's constants, gains, observer gains, the prediction horizon,
the pad-force filter's and the kinematics' params; slots ``P_*``) and a
``state`` array (observer, last model acceleration, filter; slots ``S_*``),
writing the logged terms into ``out`` in :data:`TERMS` order; the pieces
:func:`fl_mass_terms`, :func:`fl_acceleration`, :func:`fl_inverse` and
:func:`fl_bulk_modulus` are compiled too.  :func:`fl_update` is :func:`fl_law` with
the lands' flow scales at 1.0; the adaptive law
(:mod:`bbw_mj.controllers.adaptive_feedback_linearization`) passes its estimates there.  :class:`FeedbackLinearizingController`
calls them (and so would a compiled loop): bit-identical to the Python law it
replaced.  Powers that CPython evaluates with the C library's pow (v³, and the
squares of the mass derivatives) take their exponent from the kinematics'
params (KIN_THREE, KIN_TWO), as numba would fold a literal exponent into
products that round differently.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from bbw_mj.errors import ParameterError
from bbw_mj.jit import jit
from bbw_mj.params.fields import check_fields, option, quantity
from bbw_mj.params.testbed import Testbed
from bbw_mj.physics import hydraulics
from bbw_mj.physics.filters import (
    DerivativeFilter,
    derivative_filter_reset,
    derivative_filter_step,
)
from bbw_mj.physics.kinematics import (
    KIN_R2,
    KIN_THREE,
    KIN_TWO,
    LeverKinematics,
    kin_effective_mass_derivatives,
    kin_effective_mass_paper,
    kin_jacobian,
    kin_jacobian_derivatives,
    kin_piston_position,
    mass_slopes,
)
from bbw_mj.controllers.base import CompiledController, saturate_compiled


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


# -- the compiled controller (bbw_mj.jit) ----------------------------------------------
# The hydraulic helpers are jitable (bbw_mj.jit.jitable): compiled where these call them.
_orifice = hydraulics.orifice
_fluid_modulus = hydraulics.fluid_modulus
_mass_slopes = jit(mass_slopes)

#: params slots (SI): control period T; cylinder A1, A2, stroke L, dead length L0; valve
#: flow coefficient k and transition pressure p_cr; supply and tank pressure; fluid
#: bulk modulus, entrained-air fraction, polytropic exponent, p_atm, p_vapour; seal
#: friction a_f, b_f, leakage; tanh ε; gains K0, K1, K2 (eq. 16); observer gains
#: l1, l2, l3; the prediction horizon τ (hold and valve-lag compensation); 1.0 for the
#: paper's mass model; then the derivative filter of the pad force (8 slots from
#: P_FORCE_FILTER, bbw_mj.physics.filters' DF_* layout) and, to the end, the kinematics
#: of the controller's own linkage (from P_KIN, bbw_mj.physics.kinematics' KIN_* layout).
(P_PERIOD, P_A1, P_A2, P_STROKE, P_DEAD_LENGTH, P_FLOW_COEFFICIENT, P_P_TRANSITION,
 P_P_SUPPLY, P_P_TANK, P_BULK_MODULUS, P_AIR_FRACTION, P_POLYTROPIC, P_P_ATM, P_P_VAPOUR,
 P_VISCOUS, P_COULOMB, P_LEAKAGE, P_TANH_VELOCITY, P_K0, P_K1, P_K2, P_L1, P_L2, P_L3,
 P_TAU, P_PAPER_MASS, P_FORCE_FILTER) = range(27)
P_KIN = P_FORCE_FILTER + 8
#: state slots: observer estimates ŝ, v̂, â, d̂, the last model acceleration, then the
#: derivative filter's state (3 slots from S_FORCE_FILTER).
S_S_HAT, S_V_HAT, S_A_HAT, S_D_HAT, S_A_MODEL, S_FORCE_FILTER = range(6)
N_STATE = S_FORCE_FILTER + 3
#: The named terms of :func:`fl_update`'s ``out`` (and Command.terms), in log order.
TERMS = ("mass", "mass_ds", "hydraulic_stiffness", "friction_force_rate",
         "pad_force_term_rate", "valve_gain", "jerk_command", "valve_numerator", "branch",
         "s_hat", "v_hat", "a_hat", "d_hat", "force_rate")
(T_MASS, T_MASS_DS, T_HYDRAULIC_STIFFNESS, T_FRICTION_FORCE_RATE, T_PAD_FORCE_TERM_RATE,
 T_VALVE_GAIN, T_JERK_COMMAND, T_VALVE_NUMERATOR, T_BRANCH, T_S_HAT, T_V_HAT, T_A_HAT,
 T_D_HAT, T_FORCE_RATE) = range(14)
#: Central-difference step in φ of the mass derivatives, rad.
MASS_STEP = 1e-5


@jit
def fl_bulk_modulus(params, p):
    """E(p) of the controller's fluid model: :func:`bbw_mj.physics.hydraulics.bulk_modulus`
    for a scalar (constant 1/β, or entrained air with p floored at p_vapour + 1 Pa)."""
    return _fluid_modulus(p, params[P_BULK_MODULUS], params[P_AIR_FRACTION], params[P_POLYTROPIC],
                          params[P_P_ATM], params[P_P_VAPOUR])


@jit
def fl_mass_terms(params, phi):
    """(m, dm/ds_k, d²m/ds_k²) of the controller's model at φ: exact, or the paper's,
    both by central differences of step :data:`MASS_STEP` in φ."""
    kin = params[P_KIN:]
    if params[P_PAPER_MASS] != 0.0:
        h = MASS_STEP
        m0 = kin_effective_mass_paper(kin, phi)
        mp = kin_effective_mass_paper(kin, phi + h)
        mm = kin_effective_mass_paper(kin, phi - h)
        J, J1, _ = kin_jacobian_derivatives(kin, phi)
        return _mass_slopes(m0, mp, mm, J, J1, h, kin[KIN_TWO])
    return kin_effective_mass_derivatives(kin, phi, MASS_STEP)


@jit
def fl_acceleration(params, phi, v, p1, p2, pad_force, m, m_s):
    """Model acceleration s̈_k from eq. (2'), m/s²."""
    kin = params[P_KIN:]
    J = kin_jacobian(kin, phi)
    fric = params[P_VISCOUS] * v + params[P_COULOMB] * math.tanh(v / params[P_TANH_VELOCITY])
    force = p1 * params[P_A1] - p2 * params[P_A2] - fric + pad_force * kin[KIN_R2] / J
    return (force - 0.5 * m_s * v * v) / m


@jit
def fl_inverse(params, phi, s, v, a, p1, p2, pad_force, pad_force_rate, jerk, ref_v, ref_a,
               m, m_s, m_ss, out, theta1, theta2):
    """Valve command U (unsaturated) that makes s⃛_k = ``jerk`` (eqs. 9–12, corrected).

    (m, m_s, m_ss) are :func:`fl_mass_terms` at φ; ``theta1``, ``theta2`` scale the
    model's flow through chamber 1's and chamber 2's land (1.0: the model's valve; an
    estimate of the plant's in :mod:`bbw_mj.controllers.adaptive_feedback_linearization`).
    Returns (U, N, branch ±1.0) and writes out[T_MASS … T_VALVE_GAIN].
    """
    kin = params[P_KIN:]
    J, J1, _ = kin_jacobian_derivatives(kin, phi)
    r2 = kin[KIN_R2]
    phi_dot = v / J
    dFk = r2 * (pad_force_rate / J - pad_force * J1 * phi_dot / (J * J))
    eps = params[P_TANH_VELOCITY]
    th = math.tanh(ref_v / eps)
    dFf = params[P_VISCOUS] * a + params[P_COULOMB] / eps * (1.0 - th * th) * ref_a  # eq. (18)
    A1, A2 = params[P_A1], params[P_A2]
    L0 = params[P_DEAD_LENGTH]
    V1 = A1 * (L0 + s)
    V2 = A2 * (params[P_STROKE] + L0 - s)
    c1 = A1 * fl_bulk_modulus(params, p1) / V1
    c2 = A2 * fl_bulk_modulus(params, p2) / V2
    K_h = A1 * c1 + A2 * c2
    q_leak = params[P_LEAKAGE] * (p1 - p2)
    N = (m * jerk + 2.0 * m_s * v * a + 0.5 * m_ss * v ** kin[KIN_THREE] + dFf - dFk
         + K_h * v + (c1 + c2) * q_leak)                    # v³: the C library's pow
    k, pc = params[P_FLOW_COEFFICIENT], params[P_P_TRANSITION]
    ps, pt = params[P_P_SUPPLY], params[P_P_TANK]
    if N > 0.0:
        G = k * (c1 * theta1 * _orifice(ps - p1, pc) + c2 * theta2 * _orifice(p2 - pt, pc))
        branch = 1.0
    else:
        G = k * (c1 * theta1 * _orifice(p1 - pt, pc) + c2 * theta2 * _orifice(ps - p2, pc))
        branch = -1.0
    U = N / G if G > 0.0 else 0.0
    out[T_MASS] = m
    out[T_MASS_DS] = m_s
    out[T_HYDRAULIC_STIFFNESS] = K_h
    out[T_FRICTION_FORCE_RATE] = dFf
    out[T_PAD_FORCE_TERM_RATE] = dFk
    out[T_VALVE_GAIN] = G
    return U, N, branch


@jit
def fl_reset(params, state, t, phi, p1, p2, pad_force, s, v, a, j):
    """Initialize the observer and the force filter from the first sample (at rest)."""
    state[S_S_HAT] = kin_piston_position(params[P_KIN:], phi)
    state[S_V_HAT] = 0.0
    m, m_s, _ = fl_mass_terms(params, phi)
    a_model = fl_acceleration(params, phi, 0.0, p1, p2, pad_force, m, m_s)
    state[S_A_MODEL] = a_model
    state[S_D_HAT] = -a_model      # at rest: whatever holds the piston still
    state[S_A_HAT] = 0.0
    derivative_filter_reset(state[S_FORCE_FILTER:S_FORCE_FILTER + 3], pad_force)


@jit
def fl_observe(params, state, phi, p1, p2, pad_force):
    """The estimator of one sample, from the measurement alone: the (ŝ, v̂, d̂) observer
    predicted with the last acceleration (model + disturbance) and corrected with
    s_k(φ), then the model acceleration (eq. 2') at the new v̂.  Writes the state's
    S_S_HAT … S_A_MODEL; returns (ŝ, v̂, â, d̂, m, m', m'')."""
    T = params[P_PERIOD]
    s_meas = kin_piston_position(params[P_KIN:], phi)
    s_hat0, v_hat0, d_hat0 = state[S_S_HAT], state[S_V_HAT], state[S_D_HAT]
    a_prev = state[S_A_MODEL] + d_hat0
    s_pred = s_hat0 + T * v_hat0 + 0.5 * T * T * a_prev
    v_pred = v_hat0 + T * a_prev
    r = s_meas - s_pred
    s_hat = s_pred + params[P_L1] * r
    v_hat = v_pred + params[P_L2] * r
    d_hat = d_hat0 + params[P_L3] * r
    m, m_s, m_ss = fl_mass_terms(params, phi)
    a_model = fl_acceleration(params, phi, v_hat, p1, p2, pad_force, m, m_s)
    a_hat = a_model + d_hat
    state[S_S_HAT] = s_hat
    state[S_V_HAT] = v_hat
    state[S_A_HAT] = a_hat
    state[S_D_HAT] = d_hat
    state[S_A_MODEL] = a_model
    return s_hat, v_hat, a_hat, d_hat, m, m_s, m_ss


@jit
def fl_update(params, state, out, t, phi, p1, p2, pad_force, sd, vd, ad, jd):
    """One control step (eqs. 8–18): (valve, unsaturated U); ``out`` gets :data:`TERMS`.

    Measurement (t, φ, p1, p2, F_p) and the reference's piston (s, ṡ, s̈, s⃛) as scalars.
    """
    return fl_law(params, state, out, phi, p1, p2, pad_force, sd, vd, ad, jd, 1.0, 1.0)


@jit
def fl_law(params, state, out, phi, p1, p2, pad_force, sd, vd, ad, jd, theta1, theta2):
    """:func:`fl_update` with the flow of chamber 1's and 2's land scaled by ``theta1``,
    ``theta2`` in the inverse (:func:`fl_inverse`)."""
    s_hat, v_hat, a_hat, d_hat, m, m_s, m_ss = fl_observe(params, state, phi, p1, p2,
                                                          pad_force)
    _, dF = derivative_filter_step(params[P_FORCE_FILTER:P_FORCE_FILTER + 8],
                                   state[S_FORCE_FILTER:S_FORCE_FILTER + 3], pad_force)
    e0, e1, e2 = sd - s_hat, vd - v_hat, ad - a_hat
    v_cmd = jd + params[P_K2] * e2 + params[P_K1] * e1 + params[P_K0] * e0   # eq. (17)
    # Sample-and-hold (and valve lag) compensation: the held command acts on average
    # τ = T/2 (+ the valve's lag) after the sample, while the oil spring K_h·ṡ keeps
    # changing with the motion; invert the model at the state predicted τ ahead.
    tau = params[P_TAU]
    s_eff = s_hat + tau * v_hat + 0.5 * tau * tau * a_hat
    v_eff = v_hat + tau * a_hat + 0.5 * tau * tau * v_cmd
    a_eff = a_hat + tau * v_cmd
    U, N, branch = fl_inverse(params, phi, s_eff, v_eff, a_eff, p1, p2, pad_force, dF, v_cmd,
                              vd, ad, m, m_s, m_ss, out, theta1, theta2)
    out[T_JERK_COMMAND] = v_cmd
    out[T_VALVE_NUMERATOR] = N
    out[T_BRANCH] = branch
    out[T_S_HAT] = s_hat
    out[T_V_HAT] = v_hat
    out[T_A_HAT] = a_hat
    out[T_D_HAT] = d_hat
    out[T_FORCE_RATE] = dF
    return saturate_compiled(U), U


def fl_params(model: Testbed, period: float, config: FeedbackLinearizationConfig,
              kin: LeverKinematics, force_filter: DerivativeFilter) -> np.ndarray:
    """The params array of the compiled controller (layout ``P_*``), read-only."""
    c, f, v, fr = model.cylinder, model.fluid, model.valve, model.friction
    tau = ((0.5 * period if config.hold_compensation else 0.0)
           + (config.valve_lag if config.valve_lag_compensation else 0.0))
    kin_params = kin.params_array
    p = np.zeros(P_KIN + kin_params.size)
    p[:P_FORCE_FILTER] = (
        period, c.A1, c.A2, c.stroke, c.dead_length, v.flow_coefficient, v.p_transition,
        f.p_supply, f.p_tank, f.bulk_modulus, f.air_fraction, f.polytropic_exponent, f.p_atm,
        f.p_vapour, fr.viscous, fr.coulomb, fr.leakage, config.tanh_velocity, *config.gains,
        *observer_gains(period, config.observer_bandwidth_hz), tau,
        1.0 if config.mass_model == "paper" else 0.0)
    p[P_FORCE_FILTER:P_KIN] = force_filter.params_array
    p[P_KIN:] = kin_params
    p.flags.writeable = False
    return p


class FeedbackLinearizingController(CompiledController):
    """Eqs. (8)–(18) with the errata corrected; holds its own testbed model.

    A :class:`~bbw_mj.controllers.base.CompiledController` of :func:`fl_reset` /
    :func:`fl_update` on ``params`` (:func:`fl_params`) and ``state``;
    ``force_filter`` keeps its state inside ``state`` (a view), so its
    ``value``/``derivative`` are the controller's.
    """

    name = "feedback-linearization"
    term_names = TERMS   #: names of the update's ``out`` slots (the logged terms)
    compiled_reset = fl_reset
    compiled_update = fl_update

    def __init__(self, model: Testbed, period: float,
                 config: FeedbackLinearizationConfig | None = None):
        period = float(period)
        config = config or FeedbackLinearizationConfig()
        if not period > 0:
            raise ParameterError("period", period, "> 0 s")
        # Mass behind the strain gauge: the pad's share of I_pedal is outboard of it.
        kin = LeverKinematics.from_testbed(model)
        self.kin = dataclasses.replace(
            kin, I_pedal=model.inertia.I_pedal - model.inertia.pad_mass * model.geometry.r2 ** 2)
        self.force_filter = DerivativeFilter(config.force_filter_hz, period)
        super().__init__(period, fl_params(model, period, config, self.kin, self.force_filter),
                         np.zeros(N_STATE), model=model, config=config)
        self.force_filter.state_array = self.state[S_FORCE_FILTER:S_FORCE_FILTER + 3]

    # -- model pieces ---------------------------------------------------------
    def mass_terms(self, phi: float) -> tuple[float, float, float]:
        """(m, dm/ds_k, d²m/ds_k²) of the controller's model at φ (:func:`fl_mass_terms`)."""
        return fl_mass_terms(self.params, float(phi))

    def acceleration(self, phi, v, p1, p2, pad_force, m, m_s) -> float:
        """Model acceleration s̈_k from eq. (2'), m/s² (:func:`fl_acceleration`)."""
        return fl_acceleration(self.params, float(phi), float(v), float(p1), float(p2),
                               float(pad_force), float(m), float(m_s))

    def inverse(self, phi, s, v, a, p1, p2, pad_force, pad_force_rate, jerk, ref_v, ref_a):
        """Valve command U (unsaturated) that makes s⃛_k = ``jerk`` (eqs. 9–12, corrected).

        Returns (U, N, branch, terms) with the named intermediate terms (:func:`fl_inverse`).
        """
        phi = float(phi)
        m, m_s, m_ss = fl_mass_terms(self.params, phi)
        out = np.zeros(len(TERMS))
        U, N, branch = fl_inverse(self.params, phi, float(s), float(v), float(a), float(p1),
                                  float(p2), float(pad_force), float(pad_force_rate),
                                  float(jerk), float(ref_v), float(ref_a), m, m_s, m_ss, out,
                                  1.0, 1.0)
        # Logged names (docs/logs.md): lower case, as ros2msg field names must be.
        return U, N, int(branch), dict(zip(TERMS[:T_VALVE_GAIN + 1], out.tolist()))

    @staticmethod
    def terms_of(out) -> dict:
        """The named terms of one update from its ``out`` array (:data:`TERMS` order)."""
        terms = dict(zip(TERMS, out.tolist()))
        terms["branch"] = int(out[T_BRANCH])
        return terms
