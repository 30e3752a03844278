"""Compiled (numba) hydraulic callbacks: :mod:`bbw_mj.rig.plant`'s update at C speed.

The plant's per-step update is the hot path: in Python it costs about three
times MuJoCo's own step.  Here the same function,
:func:`bbw_mj.physics.hydraulics.hydraulic_step` (eqs. (2), (6), (7)), compiled
with ``numba.njit``, runs inside ``numba.cfunc`` callbacks that MuJoCo calls
directly, so the two paths give bit-identical runs.  The addresses of the MjData
arrays the callbacks touch sit in tables at fixed addresses, so one (model,
data) pair is served at a time; :func:`bbw_mj.rig.plant.hydraulics_installed`
uses them when one plant runs alone and numba is installed, and the Python
callbacks otherwise (two models at once, entrained air, ``BBW_MJ_NATIVE=0``).
"""

from __future__ import annotations

import numpy as np

try:
    import numba
    from numba import types
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

from bbw_mj.jit import jit
from bbw_mj.physics import hydraulics

#: Layout of the state vector shared with Python: force, q1, q2, q_leak, opening, cavitation.
STATE_FIELDS = ("force", "q1", "q2", "q_leak", "valve_opening", "cavitation_steps")

#: Number of constant arguments of hydraulic_step (hydraulics.step_constants).
N_CONSTANTS = 24

if numba is not None:
    from bbw_mj.rig.native import as_pointer as _as_pointer

    # hydraulic_step's helpers are jitable (bbw_mj.jit.jitable): compiled inline.
    _step = jit(hydraulics.hydraulic_step)
    _SIG = types.float64(types.voidptr, types.voidptr, types.int32)


def available() -> bool:
    return numba is not None


def supports(plant) -> bool:
    """The compiled path serves constant bulk modulus (the default), with or without spool."""
    return numba is not None and plant.constant_modulus


# One table of pointers, one of integers and one of the step's constants, at fixed
# addresses: the callbacks are compiled once per process against them, and binding a
# (plant, data) pair just fills the tables.  Hence one native plant at a time (the
# Python path serves the rest).
_PTRS = np.zeros(7, dtype=np.uint64)      # act, act_dot, qpos, qvel, ctrl, state, qacc
_INTS = np.zeros(10, dtype=np.int64)      # na, nq, nv, nu, aid, act_adr, qpos_adr, dof_adr, spool
_PARAMS = np.zeros(N_CONSTANTS)           # plant._step_constants
_compiled = None
_bound = None


def _compile():
    global _compiled
    if _compiled is not None:
        return _compiled
    PTRS, INTS, PARAMS = (np.uint64(x.ctypes.data) for x in (_PTRS, _INTS, _PARAMS))

    @numba.cfunc(_SIG)
    def act_dyn(m, d, i):
        ints = numba.carray(_as_pointer(INTS), (10,), np.int64)
        if i != ints[4]:
            return 0.0
        ptrs = numba.carray(_as_pointer(PTRS), (7,), np.uint64)
        c = numba.carray(_as_pointer(PARAMS), (N_CONSTANTS,), np.float64)
        act = numba.carray(_as_pointer(ptrs[0]), (ints[0],), np.float64)
        act_dot = numba.carray(_as_pointer(ptrs[1]), (ints[0],), np.float64)
        qpos = numba.carray(_as_pointer(ptrs[2]), (ints[1],), np.float64)
        qvel = numba.carray(_as_pointer(ptrs[3]), (ints[2],), np.float64)
        ctrl = numba.carray(_as_pointer(ptrs[4]), (ints[3],), np.float64)
        st = numba.carray(_as_pointer(ptrs[5]), (6,), np.float64)
        qacc = numba.carray(_as_pointer(ptrs[6]), (ints[2],), np.float64)
        A = ints[5]
        spool = ints[8] != 0
        x = act[A + 2] if spool else 0.0
        xd = act[A + 3] if spool else 0.0
        (dp1, dp2, dx, dxd, force, q1, q2, q_leak, opening, cavitated) = _step(
            c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9], c[10], c[11],
            c[12], c[13], c[14], c[15], c[16], c[17], c[18], c[19], c[20], c[21], c[22],
            c[23],
            act[A], act[A + 1], x, xd, qpos[ints[6]], qvel[ints[7]], qacc[ints[7]],
            ctrl[ints[4]])
        act_dot[A] = dp1
        act_dot[A + 1] = dp2
        if spool:
            act_dot[A + 2] = dx
            act_dot[A + 3] = dxd
        if cavitated:
            st[5] += 1.0
        st[0] = force
        st[1] = q1
        st[2] = q2
        st[3] = q_leak
        st[4] = opening
        return 0.0

    @numba.cfunc(_SIG)
    def act_bias(m, d, i):
        ints = numba.carray(_as_pointer(INTS), (10,), np.int64)
        if i != ints[4]:
            return 0.0
        ptrs = numba.carray(_as_pointer(PTRS), (7,), np.uint64)
        st = numba.carray(_as_pointer(ptrs[5]), (6,), np.float64)
        return st[0]

    _compiled = (act_dyn, act_bias)
    return _compiled


def bind(plant, data) -> np.ndarray:
    """Point the compiled callbacks at ``plant`` and ``data``; returns the shared state array."""
    global _bound
    state = np.zeros(len(STATE_FIELDS))
    arrays = (data.act, data.act_dot, data.qpos, data.qvel, data.ctrl, state, data.qacc)
    _PTRS[:] = [a.ctypes.data for a in arrays]
    _INTS[:] = [data.act.size, data.qpos.size, data.qvel.size, data.ctrl.size,
                plant.actuator_id, plant.act_adr, plant.qpos_adr, plant.dof_adr,
                1 if plant.act_num == 4 else 0, 0]
    _PARAMS[:] = plant._step_constants
    _bound = (plant, data, state)   # keep the arrays alive while bound
    return state


def callbacks():
    """The compiled (act_dyn, act_bias) ctypes callbacks."""
    dyn, bias = _compile()
    return dyn.ctypes, bias.ctypes


def unbind() -> None:
    global _bound
    _bound = None
    _PTRS[:] = 0
