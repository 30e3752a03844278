"""A user's compiled controller in the compiled loop: copy this file and change the law.

Run: ``python examples/compiled_controller.py`` (from the repository root).  It
runs the reference fast-apply case with :class:`PositionPD`, first in the
compiled loop (``simulate``'s default), then in the Python loop
(``compiled=False``), and prints the peak tracking error and the wall time of each.

Every command runs it by its file and class, with its constructor's keywords as
options (the class is built as ``PositionPD(model_testbed, period, **options)``)::

    bbw-mj run --controller examples/compiled_controller.py:PositionPD \\
        --controller-option kd=0.5
    bbw-mj compare reference --controller examples/compiled_controller.py:PositionPD \\
        --controller pid

The law, on the piston position s (from the measured pedal angle by the exact
kinematics of the controller's model) and the reference piston motion s_kd, ṡ_kd:

    U = kp·(s_kd − s) + kd·(ṡ_kd − v̂) + kff±·ṡ_kd,   v̂ = (s − s_prev)/T,

saturated to [−1, 1] (kff₊ for ṡ_kd > 0, kff₋ otherwise).  Gains: kp and kff± of
the PI baseline's tuning on the controller's model (controllers/pid_tuning.py),
kd = 0 unless given.  docs/control.md, "Compiled and Python controllers",
explains each piece.
"""

from __future__ import annotations

import numpy as np

from bbw_mj.physics.kinematics import LeverKinematics, kin_piston_position
from bbw_mj.controllers.base import CompiledController, controller_jit, saturate_compiled

# -- the compiled law: slots of params (read-only) and state, the logged terms ----------
P_PERIOD, P_KP, P_KD, P_KFF_EXTEND, P_KFF_RETRACT, P_KIN = range(6)   # kinematics from P_KIN
S_PREVIOUS = 0                                                       # s at the last sample, m
N_STATE = 1
TERMS = ("s_hat", "v_hat", "error", "p_term", "d_term", "ff_term")


@controller_jit
def pd_reset(params, state, t, phi, p1, p2, pad_force, s, v, a, j):
    """First sample: remember the measured piston position (no velocity yet)."""
    state[S_PREVIOUS] = kin_piston_position(params[P_KIN:], phi)


@controller_jit
def pd_update(params, state, out, t, phi, p1, p2, pad_force, s, v, a, j):
    """One sample: (U saturated, U); ``out`` gets :data:`TERMS`."""
    s_hat = kin_piston_position(params[P_KIN:], phi)
    v_hat = (s_hat - state[S_PREVIOUS]) / params[P_PERIOD]
    state[S_PREVIOUS] = s_hat
    error = s - s_hat
    p_term = params[P_KP] * error
    d_term = params[P_KD] * (v - v_hat)
    ff_term = (params[P_KFF_EXTEND] if v > 0.0 else params[P_KFF_RETRACT]) * v
    U = p_term + d_term + ff_term
    out[0], out[1], out[2], out[3], out[4], out[5] = s_hat, v_hat, error, p_term, d_term, ff_term
    return saturate_compiled(U), U


# -- the controller: builds the arrays, names the functions -------------------------------
class PositionPD(CompiledController):
    """P(D) on the piston position with velocity feed-forward, compiled; own testbed model."""

    name = "position-pd"
    term_names = TERMS
    compiled_reset = pd_reset
    compiled_update = pd_update

    def __init__(self, model, period: float, kp: float | None = None, kd: float = 0.0,
                 kff_extend: float | None = None, kff_retract: float | None = None):
        if kp is None or kff_extend is None or kff_retract is None:
            from bbw_mj.controllers.pid_tuning import tune_pid
            gains = tune_pid(model, period).gains
            kp = gains.kp if kp is None else kp
            kff_extend = gains.kff_extend if kff_extend is None else kff_extend
            kff_retract = gains.kff_retract if kff_retract is None else kff_retract
        kin = LeverKinematics.from_testbed(model).params_array
        params = np.concatenate([[period, kp, kd, kff_extend, kff_retract], kin])
        super().__init__(period, params, np.zeros(N_STATE), model=model,
                         config={"kp": kp, "kd": kd, "kff_extend": kff_extend,
                                 "kff_retract": kff_retract})


def main() -> None:
    from time import perf_counter

    from bbw_mj import load_feel_profile, load_testbed, simulate
    from bbw_mj.params.scenarios import BUILTIN

    testbed = load_testbed("reference")
    profile = load_feel_profile("conventional")
    for compiled in (True, False):
        controller = PositionPD(testbed, 1e-4)
        t0 = perf_counter()
        result = simulate(testbed, profile, BUILTIN["fast-apply"], controller, duration=0.5,
                          compiled=compiled)
        wall = perf_counter() - t0
        loop = "compiled" if result.info["compiled"] else "Python"
        print(f"{loop:8s} loop: peak |tracking error| "
              f"{np.max(np.abs(result['tracking_error'])) * 1e6:8.1f} µm, "
              f"{wall:6.2f} s wall for {result.info['duration']:.2f} s simulated")


if __name__ == "__main__":
    main()
