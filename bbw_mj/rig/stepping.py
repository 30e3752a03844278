"""The rig's physics as the loop sees it: one opaque handle and three compiled functions.

:meth:`bbw_mj.rig.accessor.Rig.physics` gathers, once per run, everything the
compiled functions below need about a model, its data and its plant into one
tuple (``physics``).  The sample loop (compiled chunk or Python driver) passes
it through unopened: how MuJoCo is stepped and where the hydraulics run is this
module's business alone.

- :func:`step_period` — ``n_steps`` physics steps, MuJoCo's sensors computed in the
  last one only;
- :func:`seal_friction` — the seal friction of the last step, N;
- :func:`state_check` — STATE_OK or the code of a non-physical state
  (:func:`bbw_mj.rig.accessor.state_code`).
"""

from __future__ import annotations

import numba
import numpy as np

from bbw_mj.jit import jit
from bbw_mj.rig.accessor import seal_friction_force, state_code
from bbw_mj.rig.native import as_pointer, call_model_data

#: Slots of ``physics[0]`` (uint64): the C step function, the model, the data, the
#: address of the model's disable flags.
P_MJ_STEP, P_MODEL, P_DATA, P_DISABLEFLAGS, N_POINTERS = range(5)
#: Slots of ``physics[1]`` (int64): disable flags with and without MuJoCo's sensors,
#: the piston's qpos and dof, the first chamber activation.
(P_FLAGS, P_FLAGS_NO_SENSORS, P_PISTON_QPOS, P_PISTON_DOF, P_ACT, N_INDICES) = range(6)
#: Slots of ``physics[2]`` (float64): the physical state's bounds (Rig.check_state).
P_P_MAX, P_S_HI, N_BOUNDS = range(3)


@jit
def _write_int32(address, value):
    """Store ``value`` in the int32 at ``address`` (here: mjModel's disable flags)."""
    numba.carray(as_pointer(address), (1,), np.int32)[0] = value


@jit
def step_period(physics, n_steps):
    """``n_steps`` (≥ 1) physics steps of the rig; MuJoCo's sensors in the last one only."""
    pointers, indices = physics[0], physics[1]
    fn, model, data = pointers[P_MJ_STEP], pointers[P_MODEL], pointers[P_DATA]
    if n_steps > 1:
        _write_int32(pointers[P_DISABLEFLAGS], indices[P_FLAGS_NO_SENSORS])
        for _ in range(n_steps - 1):
            call_model_data(fn, model, data)
        _write_int32(pointers[P_DISABLEFLAGS], indices[P_FLAGS])
    call_model_data(fn, model, data)


@jit
def seal_friction(physics):
    """Seal friction on the piston along +s_k in the last step, N (eq. 3 in the plant)."""
    return seal_friction_force(physics[0][P_DATA], physics[4], physics[8],
                               physics[1][P_PISTON_DOF])


@jit
def state_check(physics):
    """STATE_OK, or the :func:`bbw_mj.rig.accessor.state_code` of the rig's state now."""
    indices, bounds = physics[1], physics[2]
    return state_code(physics[3], physics[5], physics[6], physics[7], indices[P_ACT],
                      indices[P_PISTON_QPOS], indices[P_PISTON_DOF], bounds[P_P_MAX],
                      bounds[P_S_HI])
