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

from bbw_mj.errors import ParameterError
from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.filters import StateVariableFilter
from bbw_mj.physics.kinematics import LeverKinematics
from bbw_mj.signals import Command, Measurement, Reference
from controllers.base import saturate
from controllers.pid_tuning import PidConfig, PidGains, tune_pid

__all__ = ["PidController"]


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

