"""Baseline: PI(D) piston-position control with velocity feed-forward (docs/baseline.md).

The controller a practitioner would put on a valve-driven cylinder, with the gains
of a stated tuning procedure (:mod:`bbw_mj.controllers.pid_tuning`) on its own model.

Control law at each sample (e = s_kd − s_k, ṡ_k from a 2nd-order critical
state-variable filter of the measured s_k):

    U = kp·e + I + kd·(ṡ_kd − ṡ_k) + kff±·ṡ_kd,   I ← I + ki·T·e  (backward Euler)

with conditional integration (I is frozen while the command is saturated and
e pushes it further out) and |I| ≤ 1.

The per-sample law is compiled (:mod:`bbw_mj.jit`): :func:`pid_reset` /
:func:`pid_update` on a read-only ``params`` array (:func:`pid_params`: period,
gains, anti-windup flag, the controller model's kinematics, the velocity
filter's matrices; slots ``P_*``) and a ``state`` array (the integral, the
velocity filter's state; slots ``S_*``); the terms are written into ``out`` in
:data:`TERMS` order.  :class:`PidController` calls them.
"""

from __future__ import annotations

import numpy as np

from bbw_mj.errors import ParameterError
from bbw_mj.jit import jit
from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.filters import (
    SVF_X,
    StateVariableFilter,
    state_variable_filter_reset,
    state_variable_filter_step,
)
from bbw_mj.physics.kinematics import LeverKinematics, kin_piston_position
from bbw_mj.controllers.base import CompiledController, saturate_compiled
from typing import TYPE_CHECKING

if TYPE_CHECKING:      # the tuning (scipy.signal, scipy.optimize) is imported when a PI is built
    from bbw_mj.controllers.pid_tuning import PidConfig, PidGains

__all__ = ["PidController", "pid_params", "pid_reset", "pid_update", "TERMS"]

# -- the compiled law ---------------------------------------------------------------
#: params slots: period T; kp, ki, kd, kff_extend, kff_retract; 1.0 with anti-windup;
#: from P_FILTER the velocity filter's params (2nd order: 2 + 4 + 4 slots,
#: bbw_mj.physics.filters' SVF_* layout), from P_KIN to the end the kinematics of the
#: controller's model (bbw_mj.physics.kinematics' KIN_* layout).
P_PERIOD, P_KP, P_KI, P_KD, P_KFF_EXTEND, P_KFF_RETRACT, P_ANTI_WINDUP, P_FILTER = range(8)
_FILTER_PARAMS = 2 + 4 + 4
P_KIN = P_FILTER + _FILTER_PARAMS
#: state slots: the integral I, then the velocity filter's state (1 + 2·2 slots).
S_INTEGRAL, S_FILTER = 0, 1
_FILTER_STATE = 1 + 2 * 2
N_STATE = S_FILTER + _FILTER_STATE
#: The named terms of :func:`pid_update`'s ``out`` (and Command.terms), in log order.
TERMS = ("s_hat", "v_hat", "error", "p_term", "i_term", "d_term", "ff_term",
         "integrator_frozen")
(T_S_HAT, T_V_HAT, T_ERROR, T_P_TERM, T_I_TERM, T_D_TERM, T_FF_TERM,
 T_INTEGRATOR_FROZEN) = range(8)


@jit
def pid_reset(params, state, t, phi, p1, p2, pad_force, s, v, a, j):
    """Start at the measured piston position, at rest; integral 0."""
    s_meas = kin_piston_position(params[P_KIN:], phi)
    state_variable_filter_reset(params[P_FILTER:P_FILTER + _FILTER_PARAMS],
                                state[S_FILTER:S_FILTER + _FILTER_STATE], s_meas)
    state[S_INTEGRAL] = 0.0


@jit
def pid_update(params, state, out, t, phi, p1, p2, pad_force, sd, vd, ad, jd):
    """One sample of the law: (valve, unsaturated U); ``out`` gets :data:`TERMS`."""
    s = kin_piston_position(params[P_KIN:], phi)
    fstate = state[S_FILTER:S_FILTER + _FILTER_STATE]
    state_variable_filter_step(params[P_FILTER:P_FILTER + _FILTER_PARAMS], fstate, s)
    v = fstate[SVF_X + 1]
    e = sd - s
    ff = (params[P_KFF_EXTEND] if vd > 0.0 else params[P_KFF_RETRACT]) * vd
    p_term = params[P_KP] * e
    d_term = params[P_KD] * (vd - v)
    integral0 = state[S_INTEGRAL]
    integral = integral0 + params[P_KI] * params[P_PERIOD] * e
    frozen = 0.0
    if params[P_ANTI_WINDUP] != 0.0:
        trial = p_term + integral + d_term + ff
        if abs(trial) > 1.0 and trial * e > 0.0:
            integral = integral0                 # conditional integration
            frozen = 1.0
        integral = integral if integral > -1.0 else -1.0     # min(1, max(−1, I))
        integral = integral if integral < 1.0 else 1.0
    state[S_INTEGRAL] = integral
    U = p_term + integral + d_term + ff
    out[T_S_HAT] = s
    out[T_V_HAT] = v
    out[T_ERROR] = e
    out[T_P_TERM] = p_term
    out[T_I_TERM] = integral
    out[T_D_TERM] = d_term
    out[T_FF_TERM] = ff
    out[T_INTEGRATOR_FROZEN] = frozen
    return saturate_compiled(U), U


def pid_params(period: float, gains: PidGains, config: PidConfig, kin: LeverKinematics,
               velocity_filter: StateVariableFilter) -> np.ndarray:
    """The params array of :func:`pid_update` (layout ``P_*``), read-only."""
    kin_params = kin.params_array
    if velocity_filter.params_array.size != _FILTER_PARAMS:
        raise ParameterError("velocity_filter", velocity_filter.order, "a 2nd-order filter")
    p = np.zeros(P_KIN + kin_params.size)
    p[:P_FILTER] = (period, gains.kp, gains.ki, gains.kd, gains.kff_extend, gains.kff_retract,
                    1.0 if config.anti_windup else 0.0)
    p[P_FILTER:P_KIN] = velocity_filter.params_array
    p[P_KIN:] = kin_params
    p.flags.writeable = False
    return p


# -- the controller -------------------------------------------------------------------
class PidController(CompiledController):
    """PI(D) on the piston position with velocity feed-forward; own testbed model.

    Sees only measurements: s_k = s_k(φ_measured) by the exact kinematics, ṡ_k
    from a 2nd-order state-variable filter of it.  Gains from :func:`tune_pid`
    on ``model`` unless ``gains`` are given.  A
    :class:`~bbw_mj.controllers.base.CompiledController` of :func:`pid_reset` /
    :func:`pid_update`.
    """

    name = "pid"
    term_names = TERMS   #: names of the update's ``out`` slots (the logged terms)
    compiled_reset = pid_reset
    compiled_update = pid_update

    def __init__(self, model: Testbed, period: float, config: PidConfig | None = None,
                 gains: PidGains | None = None):
        period = float(period)
        if not period > 0:
            raise ParameterError("period", period, "> 0 s")
        from bbw_mj.controllers.pid_tuning import PidConfig, tune_pid
        config = config or PidConfig()
        self.tuning = None if gains is not None else tune_pid(model, period, config)
        self.gains = gains if gains is not None else self.tuning.gains
        self.kin = LeverKinematics.from_testbed(model)
        self.velocity_filter = StateVariableFilter(2, self.gains.velocity_filter_hz, period,
                                                   kind="critical")
        super().__init__(period, pid_params(period, self.gains, config, self.kin,
                                            self.velocity_filter),
                         np.zeros(N_STATE), model=model, config=config)
        # The filter's state lives in the controller's (a view): one state per run.
        self.velocity_filter.state_array = self.state[S_FILTER:S_FILTER + _FILTER_STATE]
