"""The trajectory generation module (Fig. 4): feel law → filtered derivatives → piston.

Per control sample: the measured pad force drives the pedal-feel solver of
eq. (1) (travel s), a state-variable filter delivers consistent (s, ṡ, s̈, s⃛),
and the exact kinematics map them to the piston coordinate (s_kd and its
derivatives) with φ = s/r2.

The sample is one compiled function, :func:`reference_step`, chaining the
compiled blocks (:func:`bbw_mj.feel.solver.pedal_feel_step`,
:func:`bbw_mj.physics.filters.state_variable_filter_step`,
:func:`bbw_mj.physics.kinematics.kin_piston_derivatives`) on their params and
state arrays; :class:`ReferenceGenerator` owns those arrays (``feel``,
``svf``, ``kin``) and calls it.
"""

from __future__ import annotations

from bbw_mj.feel.solver import PHASE_NAMES, PedalFeel, check_step_inputs, pedal_feel_step
from bbw_mj.jit import jit
from bbw_mj.physics.filters import SVF_X, StateVariableFilter, state_variable_filter_step
from bbw_mj.physics.kinematics import LeverKinematics, kin_piston_derivatives
from bbw_mj.signals import Reference


@jit
def reference_step(feel_params, feel_state, svf_params, svf_state, kin_params, dt, inv_r2, F):
    """One sample: pad force F (N) → (s, ṡ, s_f, ṡ_f, s̈_f, s⃛_f, s_kd, ṡ_kd, s̈_kd, s⃛_kd, phase).

    s, ṡ: the feel solution of eq. (1) over dt (m, m/s; F finite, the caller
    checks); s_f…s⃛_f: the state-variable filter's state after the sample (FOH
    filter of order >= 4, m/sⁱ); s_kd…s⃛_kd: their image at the piston with
    φ = s/r2 (``inv_r2`` = 1/r2, m/sⁱ); phase: the feel's phase code.
    """
    s, sd, phase = pedal_feel_step(feel_params, feel_state, F, dt)
    state_variable_filter_step(svf_params, svf_state, s)
    x0 = svf_state[SVF_X]
    x1 = svf_state[SVF_X + 1]
    x2 = svf_state[SVF_X + 2]
    x3 = svf_state[SVF_X + 3]
    p0, p1, p2, p3 = kin_piston_derivatives(kin_params, x0 * inv_r2, x1 * inv_r2,
                                            x2 * inv_r2, x3 * inv_r2)
    return s, sd, x0, x1, x2, x3, p0, p1, p2, p3, phase


class ReferenceGenerator:
    """Measured pad force (N) in, :class:`Reference` out, once per control period."""

    def __init__(self, profile, kinematics: LeverKinematics, dt_s: float, *,
                 filter_order: int = 4, filter_bandwidth_hz: float = 100.0,
                 filter_kind: str = "critical"):
        if filter_order < 4:
            raise ValueError("the reference needs jerk: filter_order >= 4")
        self.feel = PedalFeel(profile)
        # First-order hold: the feel solution is sampled, not held, and with a
        # held (ZOH) input the top state (jerk) would carry the staircase.
        self.svf = StateVariableFilter(filter_order, filter_bandwidth_hz, dt_s, kind=filter_kind,
                                       hold="foh")
        self.kin = kinematics
        self.dt = dt_s
        self.inv_r2 = 1.0 / kinematics.r2
        # Another kinematics object (duck-typed) takes the Python path of the same blocks.
        self._compiled = isinstance(kinematics, LeverKinematics)

    def reset(self, travel_m: float = 0.0) -> None:
        self.feel.reset(travel_m)
        self.svf.reset(travel_m)

    def step(self, pad_force_N: float) -> Reference:
        if not self._compiled:
            return self._step_python(pad_force_N)
        F, dt = check_step_inputs(pad_force_N, self.dt)
        s, sd, x0, x1, x2, x3, p0, p1, p2, p3, phase = reference_step(
            self.feel.params_array, self.feel.state_array, self.svf.params_array,
            self.svf.state_array, self.kin.params_array, dt, self.inv_r2, F)
        return Reference(s, sd, (x0, x1, x2, x3), (p0, p1, p2, p3), PHASE_NAMES[phase])

    def _step_python(self, pad_force_N: float) -> Reference:
        s, sd = self.feel.step(pad_force_N, self.dt)
        x = self.svf.step(s)
        k = self.inv_r2
        piston = self.kin.piston_derivatives(x[0] * k, x[1] * k, x[2] * k, x[3] * k)
        return Reference(s, sd, (float(x[0]), float(x[1]), float(x[2]), float(x[3])),
                         tuple(float(p) for p in piston), self.feel.phase)
