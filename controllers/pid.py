"""Baseline: PI(D) piston-position control with velocity feed-forward (docs/baseline.md).

The controller a practitioner would put on a valve-driven cylinder, tuned by a
stated procedure on the plant linearized at an operating point (default: rest).

Linear model (:func:`linearize`), states δx = (s_k, ṡ_k, p1, p2), input δU,
output δs_k; Coulomb friction is dropped (zero slope away from ṡ = 0):

    m·δs̈ = A1·δp1 − A2·δp2 − a_f·δṡ + K_F·δs
    δṗ1  = E1/V1·(K_q1±·δU + (K_c1 − C_L)·δp1 + C_L·δp2 − A1·δṡ)
    δṗ2  = E2/V2·(K_q2±·δU + C_L·δp1 + (K_c2 − C_L)·δp2 + A2·δṡ)

m = m(φ) (exact, barrel swing included), K_F = ∂F_k/∂s_k = −F_p·r2·J'/J³ at a
constant pad force, K_q = ∂Q/∂U one-sided (± for U ≷ 0: the valve law has a
kink at 0), K_c = ∂Q/∂p (0 for the paper's critical-centre valve at U = 0).
With K_c = C_L = K_F = 0 the U → s_k transfer function is

    s_k/U = G± / (s·(m·s² + a_f·s + K_h)),  G± = A1·E1/V1·K_q1± − A2·E2/V2·K_q2±,

K_h = A1²E1/V1 + A2²E2/V2 the oil-column stiffness.  The weighted mean pressure
w ∝ V1·A2·p1/E1 + V2·A1·p2/E2 then integrates U without reaching s_k; it is
removed before discretizing (:meth:`LinearPlant.minimal`).

Control law at each sample (e = s_kd − s_k, ṡ_k from a 2nd-order critical
state-variable filter of the measured s_k):

    U = kp·e + I + kd·(ṡ_kd − ṡ_k) + kff±·ṡ_kd,   I ← I + ki·T·e  (backward Euler)

with conditional integration (I is frozen while the command is saturated and
e pushes it further out) and |I| ≤ 1.

Tuning (:func:`tune_pid`), on the ZOH-discretized loop of both flow
directions: kp such that the gain margin and the loop gain at the lightly damped
oil-column resonance (ζ ≈ 0.01) both clear 6 dB, lowered if the phase margin
is below 45°; ki = kp·ω_c/10, ω_c the crossover of the proportional loop;
kd = kp·T_d with T_d = 0 by default (velocity feedback cannot damp the oil
column); kff± = the inverse steady velocity gain of the running valve
(:func:`running_state`) per direction, or K_h/G± ('rest').  docs/baseline.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import brentq, fsolve, minimize_scalar
from scipy.signal import cont2discrete

from bbw_mj.errors import ParameterError
from bbw_mj.filters import StateVariableFilter
from bbw_mj.hydraulics import (bulk_modulus, chamber_volumes, rest_pressures, valve_flow_slopes,
                               valve_flows)
from bbw_mj.kinematics import LeverKinematics
from bbw_mj.params import Testbed
from bbw_mj.signals import Command, Measurement, Reference
from bbw_mj.tomlio import check_fields, option, quantity

from .base import saturate

__all__ = ["OperatingPoint", "LinearPlant", "linearize", "Margins", "PidGains", "PidTuning",
           "PidConfig", "controller_state_space", "loop_response", "loop_margins",
           "closed_loop_poles", "SampledLoop", "RunningState", "running_state",
           "feedforward_gains", "tune_pid", "PidController"]

EXTEND, RETRACT = +1, -1
_DIRECTIONS = (EXTEND, RETRACT)


# -- linear plant -------------------------------------------------------------------
@dataclass(frozen=True)
class OperatingPoint:
    """Where the plant is linearized (SI)."""

    phi: float                  #: rad, pedal angle
    pad_force: float            #: N, constant driver force F_p
    s_k: float                  #: m, piston position
    p1: float                   #: Pa
    p2: float                   #: Pa
    mass: float                 #: kg, m(φ)
    stiffness: float            #: N/m, oil column K_h = A1²E1/V1 + A2²E2/V2
    load_stiffness: float       #: N/m, K_F = ∂F_k/∂s_k at constant F_p
    force_gain_extend: float    #: N/s per unit U, G₊ = ∂(A1·ṗ1 − A2·ṗ2)/∂U for U > 0
    force_gain_retract: float   #: N/s per unit U, G₋, the same for U < 0 (also > 0)

    @property
    def omega_h(self) -> float:
        """Oil-column natural frequency √(K_h/m), rad/s."""
        return math.sqrt(self.stiffness / self.mass)

    def velocity_gain(self, direction: int) -> float:
        """G±/K_h, m/s of piston velocity per unit U (direction +1: U > 0, −1: U < 0)."""
        g = self.force_gain_extend if direction > 0 else self.force_gain_retract
        return g / self.stiffness


@dataclass(frozen=True)
class LinearPlant:
    """Continuous model δẋ = A±·δx + B±·δU, δs_k = C·δx (SI, states named in ``states``).

    ± is the sign of U (or of the spool position): the flow gains differ per side.
    """

    A_extend: np.ndarray
    B_extend: np.ndarray
    A_retract: np.ndarray
    B_retract: np.ndarray
    C: np.ndarray
    states: tuple
    op: OperatingPoint
    damping_ratio: float        #: 1, ζ = a_f/(2·m·ω_h) of the oil column (valve closed)
    load_transform: np.ndarray  #: maps the states to (s_k, ṡ_k, F, w[, spool…])

    def matrices(self, direction: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C) for direction +1 (extend, U > 0) or −1 (retract, U < 0)."""
        if direction > 0:
            return self.A_extend, self.B_extend, self.C
        return self.A_retract, self.B_retract, self.C

    def minimal(self, direction: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple]:
        """(A, B, C, names) in (s_k, ṡ_k, F, w[, spool, spool_rate]) coordinates.

        F = A1·p1 − A2·p2 (N), w the weighted mean pressure (Pa).  w is dropped
        when it reaches no other state (critical centre, no leakage): it is then
        an unobservable integrator of U and the rest is the minimal U → s_k model.
        """
        A, B, C = self.matrices(direction)
        T = self.load_transform
        Ti = np.linalg.inv(T)
        A, B, C = T @ A @ Ti, T @ B, C @ Ti
        names = ("s_k", "v_k", "F", "w") + self.states[4:]
        sc = _state_scale(names, self.op)
        As = A * sc[:, None] / sc[None, :]
        others = [i for i in range(len(names)) if i != 3]
        if np.max(np.abs(As[others, 3])) < 1e-9 * self.op.omega_h:
            A = A[np.ix_(others, others)]
            B, C = B[others], C[others]
            names = tuple(names[i] for i in others)
        return A, B, C, names

    def discretize(self, period: float, direction: int, minimal: bool = True):
        """ZOH discretization at ``period`` s (scipy.signal.cont2discrete): (Ad, Bd, Cd).

        ``minimal`` uses :meth:`minimal`; otherwise the (s_k, ṡ_k, p1, p2…) states.
        Done in coordinates where every state is in metres of equivalent piston
        motion (a well-conditioned matrix exponential), then mapped back.
        """
        if minimal:
            A, B, C, names = self.minimal(direction)
        else:
            (A, B, C), names = self.matrices(direction), self.states
        sc = _state_scale(names, self.op)
        As, Bs, Cs = A * sc[:, None] / sc[None, :], B * sc, C / sc
        Ad, Bd, Cd, _, _ = cont2discrete((As, Bs[:, None], Cs[None, :], np.zeros((1, 1))),
                                         period, method="zoh")
        return Ad * (1.0 / sc)[:, None] * sc[None, :], Bd[:, 0] / sc, Cd[0] * sc


def _state_scale(names: tuple, op: OperatingPoint) -> np.ndarray:
    """Factor per state that turns it into metres of equivalent piston motion."""
    w, k = op.omega_h, op.stiffness
    v_gain = max(op.velocity_gain(EXTEND), op.velocity_gain(RETRACT), 1e-12)
    # Pressures: Pa × (a ~1e-3 m² area) / K_h.  Only the conditioning matters.
    table = {"s_k": 1.0, "v_k": 1.0 / w, "F": 1.0 / k, "p1": 1e-3 / k, "p2": 1e-3 / k,
             "w": 1e-3 / k, "spool": v_gain / w, "spool_rate": v_gain / w / w}
    return np.array([table[n] for n in names])


def linearize(testbed: Testbed, phi: float = 0.0, pad_force: float = 0.0) -> LinearPlant:
    """Linearize valve, chambers and lever at pedal angle ``phi`` (rad) under a constant
    pad force ``pad_force`` (N), valve centred (U = 0).

    Pressures from :func:`bbw_mj.hydraulics.rest_pressures` (p2 at mid supply, p1
    from the force balance against F_k = F_p·r2/J): an equilibrium of the
    critical-centre, leak-free valve.  A testbed with spool dynamics adds the
    states (spool, spool_rate); the flows then follow the spool position.
    """
    kin = LeverKinematics.from_testbed(testbed)
    cyl, fl, va, fr = testbed.cylinder, testbed.fluid, testbed.valve, testbed.friction
    r2 = testbed.geometry.r2
    s0 = float(kin.piston_position(phi))
    J, J1, _ = (float(x) for x in kin.jacobian_derivatives(phi))
    p1, p2 = rest_pressures(cyl, fl, rod_force=pad_force * r2 / J)
    m = float(kin.effective_mass(phi))
    k_f = -pad_force * r2 * J1 / J ** 3
    A1, A2 = cyl.A1, cyl.A2
    v1, v2 = chamber_volumes(s0, cyl)
    e1, e2 = float(bulk_modulus(p1, fl)), float(bulk_modulus(p2, fl))
    c1, c2 = e1 / v1, e2 / v2
    kc1, kc2 = valve_flow_slopes(0.0, p1, p2, va, fl)
    cl = fr.leakage
    # One-sided flow gains: the land openings are linear in U on each side of 0
    # (and of ±underlap), so a small one-sided difference is exact to rounding.
    du = 1e-6 if va.underlap == 0.0 else min(1e-6, 0.5 * va.underlap)
    q0 = np.array(valve_flows(0.0, p1, p2, va, fl))
    kq_p = (np.array(valve_flows(du, p1, p2, va, fl)) - q0) / du
    kq_m = (q0 - np.array(valve_flows(-du, p1, p2, va, fl))) / du
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [k_f / m, -fr.viscous / m, A1 / m, -A2 / m],
        [0.0, -c1 * A1, c1 * (kc1 - cl), c1 * cl],
        [0.0, c2 * A2, c2 * cl, c2 * (kc2 - cl)],
    ])
    b_p = np.array([0.0, 0.0, c1 * kq_p[0], c2 * kq_p[1]])
    b_m = np.array([0.0, 0.0, c1 * kq_m[0], c2 * kq_m[1]])
    C = np.array([1.0, 0.0, 0.0, 0.0])
    states = ("s_k", "v_k", "p1", "p2")
    wm = v1 * A2 / e1 + v2 * A1 / e2
    T = np.eye(4)
    T[2, 2:4] = [A1, -A2]
    T[3, 2:4] = [v1 * A2 / e1 / wm, v2 * A1 / e2 / wm]
    if va.spool_dynamics:
        w = 2 * math.pi * va.spool_frequency
        z = va.spool_damping
        spool = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
        mats = []
        for b in (b_p, b_m):
            a = np.zeros((6, 6))
            a[:4, :4] = A
            a[:4, 4] = b                       # flows follow the spool position
            a[4:, 4:] = spool
            mats.append(a)
        A_p, A_m = mats
        b_p = b_m = np.array([0.0, 0.0, 0.0, 0.0, 0.0, w * w])
        C = np.append(C, [0.0, 0.0])
        states += ("spool", "spool_rate")
        T6 = np.eye(6)
        T6[:4, :4] = T
        T = T6
    else:
        A_p = A_m = A
    K_h = A1 * A1 * c1 + A2 * A2 * c2
    G_p = A1 * c1 * kq_p[0] - A2 * c2 * kq_p[1]
    G_m = A1 * c1 * kq_m[0] - A2 * c2 * kq_m[1]
    op = OperatingPoint(float(phi), float(pad_force), s0, float(p1), float(p2), m, K_h, k_f,
                        float(G_p), float(G_m))
    zeta = fr.viscous / (2.0 * m * op.omega_h)
    return LinearPlant(A_p, b_p, A_m, b_m, C, states, op, zeta, T)


@dataclass(frozen=True)
class RunningState:
    """Steady motion under a constant valve command (SI): all flows balanced."""

    command: float      #: 1, U
    velocity: float     #: m/s, ṡ_k
    p1: float           #: Pa
    p2: float           #: Pa

    @property
    def velocity_gain(self) -> float:
        """ṡ_k/U, m/s per unit U (the secant gain of the running valve)."""
        return self.velocity / self.command


def running_state(testbed: Testbed, command: float, phi: float = 0.0,
                  pad_force: float = 0.0) -> RunningState:
    """Steady piston velocity at constant U = ``command`` under a constant pad force.

    Solves Q1 − Q_L = A1·ṡ, Q2 + Q_L = −A2·ṡ (both chambers stationary) and
    p1·A1 − p2·A2 − a_f·ṡ + F_k = 0 with the nonlinear valve law; Coulomb
    friction is left out (as in :func:`linearize`).  Unlike the instantaneous
    gain G±/K_h of the linear model at rest, this includes the slow drift of
    the pressure level to where both lands pass the same piston velocity.
    """
    if command == 0.0:
        raise ParameterError("command", command, "U != 0", "no motion at a closed valve")
    kin = LeverKinematics.from_testbed(testbed)
    cyl, fl, va, fr = testbed.cylinder, testbed.fluid, testbed.valve, testbed.friction
    A1, A2 = cyl.A1, cyl.A2
    f_k = pad_force * testbed.geometry.r2 / float(kin.jacobian(phi))
    p1r, p2r = rest_pressures(cyl, fl, rod_force=f_k)
    ps = fl.p_supply
    q_scale = abs(command) * va.rated_flow
    v_scale = q_scale / A1

    def residual(x):
        p1, p2, v = x[0] * ps, x[1] * ps, x[2] * v_scale
        q1, q2 = valve_flows(command, p1, p2, va, fl)
        ql = fr.leakage * (p1 - p2)
        return [(q1 - ql - A1 * v) / q_scale, (q2 + ql + A2 * v) / q_scale,
                (p1 * A1 - p2 * A2 - fr.viscous * v + f_k) / (ps * A1)]

    lin = linearize(testbed, phi, pad_force).op
    v0 = command * lin.velocity_gain(EXTEND if command > 0 else RETRACT)
    x, info, ok, msg = fsolve(residual, [p1r / ps, p2r / ps, v0 / v_scale], full_output=True,
                              xtol=1e-13)
    if ok != 1 or max(abs(r) for r in residual(x)) > 1e-9:
        raise ParameterError("running_state", command, "a steady motion", msg)
    return RunningState(float(command), float(x[2] * v_scale), float(x[0] * ps),
                        float(x[1] * ps))


# -- controller model and loop analysis ------------------------------------------------
@dataclass(frozen=True)
class PidGains:
    """Gains of :class:`PidController` (U is the normalized valve command)."""

    kp: float                   #: 1/m, U per m of piston error
    ki: float                   #: 1/(m·s), integral gain
    kd: float                   #: s/m, U per m/s of velocity error
    kff_extend: float           #: s/m, U per m/s of reference piston velocity ṡ_kd > 0
    kff_retract: float          #: s/m, the same for ṡ_kd < 0
    velocity_filter_hz: float   #: Hz, bandwidth of the 2nd-order velocity filter


@dataclass(frozen=True)
class Margins:
    """Stability margins of one loop (one flow direction) and its gain at the oil column."""

    gain_margin_db: float       #: dB, smallest −20·log|L| over the −180° (mod 360°) crossings
    #: with |L| < 1 (inf if there is none)
    phase_crossover_hz: float   #: Hz, where that crossing is (nan if none)
    phase_margin_deg: float     #: deg, smallest angular distance of L to −1 over the gain
    #: crossovers (meaningful together with ``stable``)
    crossover_hz: float         #: Hz, lowest gain crossover |L| = 1
    resonance_gain_db: float    #: dB, max 20·log|L| within ±30 % of the oil-column frequency
    stable: bool                #: closed-loop poles strictly inside the unit circle
    spectral_radius: float      #: 1, largest closed-loop pole modulus

    @property
    def gain_clearance_db(self) -> float:
        """min(gain margin, −resonance gain), dB: what the tuning sets to gain_margin_db."""
        return min(self.gain_margin_db, -self.resonance_gain_db)


@lru_cache(maxsize=64)
def _filter_matrices(bandwidth_hz: float, period: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of the 2nd-order critical velocity filter (read-only arrays)."""
    vf = StateVariableFilter(2, bandwidth_hz, period, kind="critical")
    return vf.Ad, vf.Bd


def controller_state_space(gains: PidGains, period: float):
    """(Ac, Bc, Cc, Dc) of the feedback part: xc⁺ = Ac·xc + Bc·y, U = Cc·xc + Dc·y.

    y is the measured s_k (m) with the reference at zero; xc = (I[k−1], filter
    state s_f, ṡ_f), without I when ki = 0.  Exactly what
    :meth:`PidController.update` computes while the command is not saturated.
    """
    Af, Bf = _filter_matrices(gains.velocity_filter_hz, period)
    c = np.array([0.0, 1.0])
    Ac = np.zeros((3, 3))
    Ac[0, 0] = 1.0
    Ac[1:, 1:] = Af
    Bc = np.concatenate([[-gains.ki * period], Bf])
    Cc = np.concatenate([[1.0], -gains.kd * (c @ Af)])
    Dc = -(gains.kp + gains.ki * period + gains.kd * float(c @ Bf))
    if gains.ki == 0.0:       # I stays 0: drop its (uncontrollable) state at z = 1
        Ac, Bc, Cc = Ac[1:, 1:], Bc[1:], Cc[1:]
    return Ac, Bc, Cc, Dc


def _freq_resp(A, B, C, D, z):
    """C·(zI − A)⁻¹·B + D for an array of complex z."""
    n = A.shape[0]
    M = z[:, None, None] * np.eye(n)[None] - A[None]
    x = np.linalg.solve(M, np.broadcast_to(B, (z.size, n))[..., None])[..., 0]
    return x @ C + D


class SampledLoop:
    """The ZOH-sampled minimal plant of one flow direction, closed by the controller.

    U[k] acts after ``delay_samples`` periods (0: the rig's default, the command
    computed from the sample at t_k is applied from t_k on).
    """

    def __init__(self, plant: LinearPlant, period: float, direction: int,
                 delay_samples: int = 0):
        self.plant, self.period, self.direction = plant, float(period), direction
        self.delay = int(delay_samples)
        self.Ad, self.Bd, self.Cd = plant.discretize(period, direction)
        self.omega = self._grid()
        self._P = self.plant_response(self.omega)

    def _grid(self) -> np.ndarray:
        """rad/s: log-spaced up to Nyquist, dense around the oil-column mode."""
        nyq = math.pi / self.period * (1 - 1e-9)
        w_h = self.plant.op.omega_h
        g = [np.logspace(math.log10(2 * math.pi * 1e-3), math.log10(nyq), 6000)]
        lo, hi = 0.7 * w_h, min(1.3 * w_h, nyq)
        if lo < hi:
            g.append(np.linspace(lo, hi, 4000))
        return np.unique(np.concatenate(g))

    def plant_response(self, omega) -> np.ndarray:
        """P(e^{jωT}) = s_k/U of the sampled plant, m per unit U."""
        z = np.exp(1j * np.asarray(omega, dtype=float) * self.period)
        return _freq_resp(self.Ad, self.Bd, self.Cd, 0.0, z)

    def response(self, gains: PidGains, omega=None) -> np.ndarray:
        """L(e^{jωT}) = z^−d·K(z)·P(z) (default: on the analysis grid)."""
        if omega is None:
            omega, P = self.omega, self._P
        else:
            omega = np.asarray(omega, dtype=float)
            P = self.plant_response(omega)
        z = np.exp(1j * omega * self.period)
        K = -_freq_resp(*controller_state_space(gains, self.period), z)
        return K * P * z ** (-self.delay)

    def poles(self, gains: PidGains) -> np.ndarray:
        """Closed-loop poles: plant, delay line and controller."""
        Ad, Bd, Cd = self.Ad, self.Bd, self.Cd
        Ac, Bc, Cc, Dc = controller_state_space(gains, self.period)
        n, nc, d = Ad.shape[0], Ac.shape[0], self.delay
        N = n + d + nc
        M = np.zeros((N, N))
        ic = slice(n + d, N)
        u_row = np.zeros(N)          # U[k] as a function of the loop state
        u_row[:n] = Dc * Cd
        u_row[ic] = Cc
        M[:n, :n] = Ad
        if d == 0:
            M[:n, :] += np.outer(Bd, u_row)
        else:
            M[:n, n + d - 1] += Bd            # applies U[k−d]
            M[n, :] = u_row
            for i in range(1, d):
                M[n + i, n + i - 1] = 1.0
        M[ic, :n] = np.outer(Bc, Cd)
        M[ic, ic] = Ac
        return np.linalg.eigvals(M)

    def crossovers(self, gains: PidGains, L=None) -> list[float]:
        """Gain crossovers |L| = 1, rad/s, ascending."""
        w = self.omega
        L = self.response(gains) if L is None else L
        lm = np.log(np.abs(L))
        f = lambda t: math.log(abs(self.response(gains, [t])[0]))
        return [brentq(f, w[i], w[i + 1], xtol=1e-12 * w[i])
                for i in np.flatnonzero(np.sign(lm[:-1]) * np.sign(lm[1:]) < 0)]

    def margins(self, gains: PidGains) -> Margins:
        """Gain and phase margins and closed-loop stability for ``gains``."""
        w = self.omega
        L = self.response(gains)
        ph = np.unwrap(np.angle(L))
        ph -= 2 * math.pi * math.floor(ph[0] / (2 * math.pi) + 1.0)   # ph[0] in (−2π, 0]

        def phase_at(x, i):  # phase continued from grid point i
            return ph[i] + float(np.angle(self.response(gains, [x])[0] / L[i]))

        wcs = self.crossovers(gains, L)
        pms = []
        for x in wcs:
            i = int(np.searchsorted(w, x)) - 1
            d = math.degrees(phase_at(x, i) + math.pi) % 360.0
            pms.append(min(d, 360.0 - d))
        gms, wps = [], []
        k_lo = math.floor((ph.min() + math.pi) / (2 * math.pi))
        k_hi = math.ceil((ph.max() + math.pi) / (2 * math.pi))
        for k in range(k_lo, k_hi + 1):          # odd multiples of −180°
            target = -math.pi + 2 * math.pi * k
            dev = ph - target
            for i in np.flatnonzero(np.sign(dev[:-1]) * np.sign(dev[1:]) < 0):
                x = brentq(lambda t: phase_at(t, i) - target, w[i], w[i + 1],
                           xtol=1e-12 * w[i])
                g = abs(self.response(gains, [x])[0])
                if g < 1.0:                          # upper gain margin
                    gms.append(-20 * math.log10(g))
                    wps.append(x)
        rho = float(np.max(np.abs(self.poles(gains))))
        j = int(np.argmin(gms)) if gms else None
        return Margins(gms[j] if gms else math.inf, wps[j] / (2 * math.pi) if gms else math.nan,
                       min(pms) if pms else math.inf,
                       wcs[0] / (2 * math.pi) if wcs else math.nan,
                       self.resonance_gain_db(gains, L), rho < 1.0, rho)

    def resonance_gain_db(self, gains: PidGains, L=None) -> float:
        """Peak 20·log|L| within ±30 % of ω_h, dB (−inf if that band is above Nyquist)."""
        w = self.omega
        L = self.response(gains) if L is None else L
        band = np.flatnonzero(np.abs(w / self.plant.op.omega_h - 1.0) <= 0.3)
        if band.size == 0:
            return -math.inf
        i = int(band[np.argmax(np.abs(L[band]))])
        lo, hi = w[max(i - 1, band[0])], w[min(i + 1, band[-1])]
        if hi > lo:
            res = minimize_scalar(lambda x: -abs(self.response(gains, [x])[0]), bounds=(lo, hi),
                                  method="bounded", options={"xatol": 1e-9 * lo})
            peak = max(-res.fun, abs(L[i]))
        else:
            peak = abs(L[i])
        return 20 * math.log10(peak)


def loop_response(plant: LinearPlant, gains: PidGains, period: float, direction: int,
                  omega, delay_samples: int = 0) -> np.ndarray:
    """Open-loop L(e^{jωT}) = z^−d·K(z)·P(z) at ``omega`` (rad/s), K the feedback part."""
    return SampledLoop(plant, period, direction, delay_samples).response(gains, omega)


def closed_loop_poles(plant: LinearPlant, gains: PidGains, period: float, direction: int,
                      delay_samples: int = 0) -> np.ndarray:
    """Poles of the sampled loop: minimal ZOH plant, d-sample delay and controller."""
    return SampledLoop(plant, period, direction, delay_samples).poles(gains)


def loop_margins(plant: LinearPlant, gains: PidGains, period: float, direction: int,
                 delay_samples: int = 0) -> Margins:
    """Gain and phase margins of the sampled loop of one flow direction."""
    return SampledLoop(plant, period, direction, delay_samples).margins(gains)


# -- tuning ---------------------------------------------------------------------------
@dataclass(frozen=True)
class PidConfig:
    """Tuning criterion and options of the baseline (SI)."""

    gain_margin_db: float = quantity("dB", "required gain margin of the sampled loop (worse "
                                     "direction)", gt=0.0, le=40.0, default=6.0)
    phase_margin_deg: float = quantity("deg", "required phase margin", gt=0.0, lt=90.0,
                                       default=45.0)
    integral_ratio: float = quantity("1", "integral corner ki/kp as a fraction of the "
                                     "proportional loop's crossover (0: P only)", ge=0.0, le=1.0,
                                     default=0.1)
    derivative_time: float = quantity("s", "T_d = kd/kp (0: no D term; docs/baseline.md)",
                                      ge=0.0, le=0.1, default=0.0)
    velocity_filter_hz: float = quantity("Hz", "bandwidth of the 2nd-order critical "
                                         "state-variable filter giving ṡ_k", gt=0.0, le=5000.0,
                                         default=500.0)
    feedforward: str = option("velocity feed-forward kff±·ṡ_kd: 'running' (steady valve "
                              "velocity gain), 'rest' (instantaneous linear gain K_h/G±) or "
                              "'off'", default="running", choices=("running", "rest", "off"))
    feedforward_command: float = quantity("1", "|U| at which the 'running' gain is taken",
                                          gt=0.0, le=1.0, default=0.1)
    anti_windup: bool = option("conditional integration while saturated", default=True)
    delay_samples: int = option("computation delay (samples) assumed by the tuning",
                                default=0, ge=0, le=4)
    tuning_points: tuple = option("operating points ((pad travel m, pad force N), …) the "
                                  "margins must hold at; the first also sets kff±",
                                  default=((0.0, 0.0),))

    def __post_init__(self) -> None:
        check_fields(self)
        if isinstance(self.delay_samples, bool) or not isinstance(self.delay_samples, int):
            raise ParameterError("delay_samples", self.delay_samples, "an integer", "wrong type")
        try:
            pts = tuple((float(a), float(b)) for a, b in self.tuning_points)
        except (TypeError, ValueError):
            raise ParameterError("tuning_points", self.tuning_points,
                                 "a sequence of (travel m, pad force N) pairs") from None
        if not pts or not all(math.isfinite(a) and math.isfinite(b) and a >= 0 and b >= 0
                              for a, b in pts):
            raise ParameterError("tuning_points", self.tuning_points,
                                 "at least one pair with travel >= 0 m and force >= 0 N")
        object.__setattr__(self, "tuning_points", pts)


@dataclass(frozen=True)
class PidTuning:
    """Result of :func:`tune_pid`: gains, the plants they were computed on, the margins."""

    gains: PidGains
    plants: tuple                       #: LinearPlant per tuning point
    period: float                       #: s
    config: PidConfig
    point_margins: tuple                #: ((extend, retract) Margins) per tuning point
    proportional_crossover_hz: float    #: Hz, ω_c/2π of the P(D) loop that sets ki
    limited_by: str                     #: 'gain margin', 'resonance gain' or 'phase margin'

    @property
    def plant(self) -> LinearPlant:
        """The first tuning point's plant (rest by default)."""
        return self.plants[0]

    @property
    def margins_extend(self) -> Margins:
        """U > 0: the tuning point with the smallest gain clearance."""
        return min((m[0] for m in self.point_margins), key=lambda m: m.gain_clearance_db)

    @property
    def margins_retract(self) -> Margins:
        """U < 0: the tuning point with the smallest gain clearance."""
        return min((m[1] for m in self.point_margins), key=lambda m: m.gain_clearance_db)

    @property
    def margins(self) -> Margins:
        """The worst loop (smallest gain clearance) over points and directions."""
        a, b = self.margins_extend, self.margins_retract
        return a if a.gain_clearance_db <= b.gain_clearance_db else b

    @property
    def velocity_constant(self) -> float:
        """K_v = kp·max(G±)/K_h at the first point, 1/s: the P loop's low-frequency gain."""
        op = self.plant.op
        return self.gains.kp * max(op.velocity_gain(EXTEND), op.velocity_gain(RETRACT))


def feedforward_gains(testbed: Testbed, config: PidConfig,
                      plant: LinearPlant | None = None) -> tuple[float, float]:
    """(kff₊, kff₋), s/m: U per m/s of reference velocity, per direction, at the first
    tuning point.

    'running': 1/(ṡ/U) of :func:`running_state` at U = ±feedforward_command;
    'rest': K_h/G±, the inverse instantaneous gain of the linear model;
    'off': zero.
    """
    if config.feedforward == "off":
        return 0.0, 0.0
    travel, force = config.tuning_points[0]
    phi = travel / testbed.geometry.r2
    if config.feedforward == "rest":
        op = (plant or linearize(testbed, phi, force)).op
        return 1.0 / op.velocity_gain(EXTEND), 1.0 / op.velocity_gain(RETRACT)
    u = config.feedforward_command
    return tuple(1.0 / running_state(testbed, d * u, phi, force).velocity_gain
                 for d in _DIRECTIONS)


@lru_cache(maxsize=32)
def tune_pid(testbed: Testbed, period: float, config: PidConfig | None = None) -> PidTuning:
    """Gains from the linearized, ZOH-sampled plant by the criterion of :class:`PidConfig`.

    1. linearize at each tuning point (default: rest only); kff± from the first;
    2. kp by root finding so that, over points and flow directions, the smallest
       of the gain margins and of the clearances −20·log|L| at the oil-column
       resonance (gain stabilization, whatever its phase) is ``gain_margin_db``,
       with ki = kp·integral_ratio·ω_c(kp) (ω_c: lowest crossover of the loops
       without the integral) and kd = kp·derivative_time;
    3. if a phase margin is then below ``phase_margin_deg``, kp is lowered until
       it is met.  Raises if a final loop is not closed-loop stable.
    Results are cached (testbed, config and the result are immutable).
    """
    cfg = config or PidConfig()
    if not period > 0:
        raise ParameterError("period", period, "> 0 s")
    r2 = testbed.geometry.r2
    plants = tuple(linearize(testbed, t / r2, f) for t, f in cfg.tuning_points)
    loops = [SampledLoop(pl, period, s, cfg.delay_samples) for pl in plants for s in _DIRECTIONS]
    kff_p, kff_m = feedforward_gains(testbed, cfg, plants[0])
    fhz = cfg.velocity_filter_hz

    def gains_for(kp: float) -> tuple[PidGains, float]:
        pd = PidGains(kp, 0.0, kp * cfg.derivative_time, kff_p, kff_m, fhz)
        wc = min((lp.crossovers(pd) or [math.nan])[0] for lp in loops)
        return dataclasses.replace(pd, ki=kp * cfg.integral_ratio * wc), wc

    def margins(log_kp: float) -> list[Margins]:
        g, _ = gains_for(math.exp(log_kp))
        return [lp.margins(g) for lp in loops]

    def gm_excess(log_kp: float) -> float:
        """dB by which the worst loop beats the gain criterion (< 0: violated)."""
        ms = margins(log_kp)
        if not all(m.stable for m in ms):
            return -100.0                       # past the stability limit
        return min(m.gain_clearance_db for m in ms) - cfg.gain_margin_db

    # Analytic first guess (continuous, P only): K_v = 2ζω_h / 10^(GM/20).
    kp0 = min(2 * pl.damping_ratio * pl.op.omega_h / 10 ** (cfg.gain_margin_db / 20)
              / max(pl.op.velocity_gain(EXTEND), pl.op.velocity_gain(RETRACT)) for pl in plants)
    lo, hi = math.log(kp0) - 3.0, math.log(kp0) + 3.0   # a factor 20 either way
    log_kp = brentq(gm_excess, lo, hi, xtol=1e-9)
    ms = margins(log_kp)
    worst = min(ms, key=lambda m: m.gain_clearance_db)
    limited = "gain margin" if worst.gain_margin_db <= -worst.resonance_gain_db \
        else "resonance gain"
    if min(m.phase_margin_deg for m in ms) < cfg.phase_margin_deg:
        log_kp = brentq(lambda x: min(m.phase_margin_deg for m in margins(x))
                        - cfg.phase_margin_deg, lo, log_kp, xtol=1e-9)
        limited = "phase margin"
        ms = margins(log_kp)
    gains, wc = gains_for(math.exp(log_kp))
    if not all(m.stable for m in ms):
        raise ParameterError("pid tuning", [m.spectral_radius for m in ms],
                             "closed-loop poles inside the unit circle",
                             "the tuned loop is unstable")
    pm = tuple((ms[2 * i], ms[2 * i + 1]) for i in range(len(plants)))
    return PidTuning(gains, plants, float(period), cfg, pm, wc / (2 * math.pi), limited)


# -- the controller -------------------------------------------------------------------
class PidController:
    """PI(D) on the piston position with velocity feed-forward; own testbed model.

    Sees only measurements: s_k = s_k(φ_measured) by the exact kinematics, ṡ_k
    from a 2nd-order state-variable filter of it.  Gains from :func:`tune_pid`
    on ``model`` unless ``gains`` are given.
    """

    name = "pid"

    def __init__(self, model: Testbed, period: float, config: PidConfig | None = None,
                 gains: PidGains | None = None):
        self.model = model
        self.period = float(period)
        if not self.period > 0:
            raise ParameterError("period", period, "> 0 s")
        self.config = config or PidConfig()
        self.tuning = None if gains is not None else tune_pid(model, self.period, self.config)
        self.gains = gains if gains is not None else self.tuning.gains
        self.kin = LeverKinematics.from_testbed(model)
        self.velocity_filter = StateVariableFilter(2, self.gains.velocity_filter_hz, self.period,
                                                   kind="critical")
        self._integral = 0.0

    def reset(self, meas: Measurement, ref: Reference) -> None:
        s = float(self.kin.piston_position(meas.pedal_angle))
        self.velocity_filter.reset(s)
        self._integral = 0.0

    def update(self, meas: Measurement, ref: Reference) -> Command:
        g, T = self.gains, self.period
        s = float(self.kin.piston_position(meas.pedal_angle))
        v = float(self.velocity_filter.step(s)[1])
        sd, vd = ref.piston[0], ref.piston[1]
        e = sd - s
        ff = (g.kff_extend if vd > 0.0 else g.kff_retract) * vd
        p_term = g.kp * e
        d_term = g.kd * (vd - v)
        integral = self._integral + g.ki * T * e
        frozen = False
        if self.config.anti_windup:
            trial = p_term + integral + d_term + ff
            if abs(trial) > 1.0 and trial * e > 0.0:
                integral = self._integral       # conditional integration
                frozen = True
            integral = min(1.0, max(-1.0, integral))
        self._integral = integral
        U = p_term + integral + d_term + ff
        return Command(saturate(U), U, {"s_hat": s, "v_hat": v, "error": e, "p_term": p_term,
                                        "i_term": integral, "d_term": d_term, "ff_term": ff,
                                        "integrator_frozen": float(frozen)})


# -- report (docs/baseline.md) ---------------------------------------------------------
def apply_points(profile, max_force: float, n: int = 9) -> tuple:
    """n tuning points (travel m, pad force N) along the apply threshold of ``profile``
    from rest up to the travel where it reaches ``max_force`` N."""
    s_end = brentq(lambda x: float(profile.apply_threshold(x)) - max_force, 1e-6, profile.s_max)
    return tuple((float(x), float(profile.apply_threshold(x)) if x > 0 else 0.0)
                 for x in np.linspace(0.0, s_end, n))


def _report(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m controllers.pid",
                                 description="Tuning of the PID baseline (docs/baseline.md); "
                                             "optional closed-loop runs.")
    ap.add_argument("--testbed", default="reference")
    ap.add_argument("--period", type=float, default=1e-4, help="control period, s")
    ap.add_argument("--feel", default="conventional")
    ap.add_argument("--feedforward", default="running", choices=("running", "rest", "off"))
    ap.add_argument("--envelope", type=float, default=None, metavar="FORCE_N",
                    help="tune over 9 points of the apply threshold up to FORCE_N (default: rest)")
    ap.add_argument("--derivative-sweep", action="store_true",
                    help="print the tuning for T_d = (0, 0.1, 0.3, 1, 3)/ω_h")
    ap.add_argument("--simulate", nargs="*", default=[], metavar="SCENARIO")
    args = ap.parse_args(argv)
    from bbw_mj.feel_profile import load_feel_profile
    from bbw_mj.params import load_testbed

    tb = load_testbed(args.testbed)
    prof = load_feel_profile(args.feel)
    cfg = PidConfig(feedforward=args.feedforward)
    if args.envelope is not None:
        cfg = dataclasses.replace(cfg, tuning_points=apply_points(prof, args.envelope))
    tun = tune_pid(tb, args.period, cfg)
    op, g = tun.plant.op, tun.gains
    print(f"rest: s_k = {op.s_k * 1e3:.3f} mm, p1 = {op.p1 / 1e5:.3f} bar, "
          f"p2 = {op.p2 / 1e5:.3f} bar, m = {op.mass:.4f} kg")
    print(f"K_h = {op.stiffness:.5g} N/m, f_h = {op.omega_h / 2 / math.pi:.2f} Hz, "
          f"zeta = {tun.plant.damping_ratio:.5f}")
    print(f"G+ = {op.force_gain_extend:.5g} N/s, G- = {op.force_gain_retract:.5g} N/s, "
          f"G/K_h: +{op.velocity_gain(EXTEND):.5f} / -{op.velocity_gain(RETRACT):.5f} m/s")
    for d in _DIRECTIONS:
        r = running_state(tb, d * cfg.feedforward_command)
        print(f"running at U = {r.command:+.2f}: v/U = {r.velocity_gain:.5f} m/s, "
              f"p1 = {r.p1 / 1e5:.3f} bar, p2 = {r.p2 / 1e5:.3f} bar")
    print(f"kp = {g.kp:.5g} 1/m, ki = {g.ki:.5g} 1/(m s), kd = {g.kd:.5g} s/m, "
          f"kff+ = {g.kff_extend:.5g} s/m, kff- = {g.kff_retract:.5g} s/m "
          f"(limited by {tun.limited_by}; K_v = {tun.velocity_constant:.4g} 1/s, "
          f"P-loop crossover {tun.proportional_crossover_hz:.4g} Hz)")
    for name, m in (("extend", tun.margins_extend), ("retract", tun.margins_retract)):
        print(f"  {name:8s} GM = {m.gain_margin_db:.3f} dB at {m.phase_crossover_hz:.2f} Hz, "
              f"|L| at resonance {m.resonance_gain_db:.3f} dB, "
              f"PM = {m.phase_margin_deg:.2f} deg at {m.crossover_hz:.3f} Hz, "
              f"stable = {m.stable} (rho = {m.spectral_radius:.6f})")
    print("these gains along the apply threshold (F_p = f_a + F_c,a); margins extend / retract:")
    for travel, fp in apply_points(prof, 600.0, 7):
        pl = linearize(tb, travel / tb.geometry.r2, fp)
        ms = [loop_margins(pl, g, args.period, d) for d in _DIRECTIONS]
        print(f"  travel {travel * 1e3:6.1f} mm F_p {fp:6.1f} N: s_k {pl.op.s_k * 1e3:6.2f} mm "
              f"m {pl.op.mass:6.2f} kg f_h {pl.op.omega_h / 2 / math.pi:6.1f} Hz "
              f"zeta {pl.damping_ratio:.4f} G+/K_h {pl.op.velocity_gain(EXTEND):.3f} "
              f"G-/K_h {pl.op.velocity_gain(RETRACT):.3f} m/s "
              f"GM {ms[0].gain_margin_db:5.2f} / {ms[1].gain_margin_db:5.2f} dB, "
              f"|L|res {ms[0].resonance_gain_db:6.2f} / {ms[1].resonance_gain_db:6.2f} dB, "
              f"PM {min(x.phase_margin_deg for x in ms):5.1f} deg")
    if args.derivative_sweep:
        for k in (0.0, 0.1, 0.3, 1.0, 3.0):
            t = tune_pid(tb, args.period, dataclasses.replace(cfg, derivative_time=k / op.omega_h))
            print(f"  T_d = {k:3.1f}/omega_h: kp = {t.gains.kp:7.3f} 1/m, kd = {t.gains.kd:.4g} "
                  f"s/m, K_v = {t.velocity_constant:6.2f} 1/s, "
                  f"crossover {t.margins.crossover_hz:.3f} Hz")
    if args.simulate:
        from bbw_mj.scenarios import load_scenario
        from bbw_mj.sim import simulate
        for name in args.simulate:
            ctrl = PidController(tb, args.period, cfg)
            r = simulate(tb, prof, load_scenario(name), ctrl, control_period=args.period)
            e = r["tracking_error"]
            print(f"{name}: peak |e| = {np.max(np.abs(e)) * 1e3:.3f} mm at t = "
                  f"{r['time'][np.argmax(np.abs(e))]:.4f} s, RMS = "
                  f"{np.sqrt(np.mean(e ** 2)) * 1e3:.3f} mm, peak |U| = "
                  f"{np.max(np.abs(r['valve_command'])):.3f}, saturated "
                  f"{np.mean(np.abs(r['valve_command_unsaturated']) > 1) * 100:.2f} % of samples, "
                  f"warnings {r.warnings}, cavitation steps {r.cavitation_steps}", flush=True)


if __name__ == "__main__":
    _report()
