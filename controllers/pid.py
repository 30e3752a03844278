"""Baseline: PI(D) piston-position control with velocity feed-forward (docs/baseline.md).

The controller a practitioner would put on a valve-driven cylinder, with the gains
of a stated tuning procedure (:mod:`controllers.pid_tuning`) on its own model.

Control law at each sample (e = s_kd − s_k, ṡ_k from a 2nd-order critical
state-variable filter of the measured s_k):

    U = kp·e + I + kd·(ṡ_kd − ṡ_k) + kff±·ṡ_kd,   I ← I + ki·T·e  (backward Euler)

with conditional integration (I is frozen while the command is saturated and
e pushes it further out) and |I| ≤ 1.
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

