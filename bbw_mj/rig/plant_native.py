"""Compiled (numba) hydraulic callbacks: the same update as :mod:`bbw_mj.plant`, in C speed.

The plant's per-step update is the hot path: in Python it costs ~6 µs per
physics step against ~3 µs for MuJoCo's own step.  Here the identical
equations (:func:`bbw_mj.hydraulics.implicit_chamber_pressure`, jitted) run in
``numba.cfunc`` callbacks that MuJoCo calls directly.  The addresses of the
MjData arrays they touch are compiled in as constants, so a pair of callbacks
serves exactly one (model, data) pair; :func:`bbw_mj.plant.hydraulics_installed`
uses them when one plant runs alone and numba is installed, and the Python
callbacks otherwise (two models at once, entrained air).  numba is optional
(``pip install bbw-mj[fast]``).
"""

from __future__ import annotations

import numpy as np

try:
    import numba
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

from bbw_mj.physics.hydraulics import implicit_chamber_pressure, land_flows, spool_step

#: Layout of the state vector shared with Python: force, q1, q2, q_leak, opening, cavitation.
STATE_FIELDS = ("force", "q1", "q2", "q_leak", "valve_opening", "cavitation_steps")

if numba is not None:
    @intrinsic
    def _as_pointer(typingctx, address):
        """uint64 address → void* (numba has no built-in cast)."""
        sig = types.voidptr(types.uint64)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], cgutils.voidptr_t)
        return sig, codegen

    _implicit = numba.njit(cache=True)(implicit_chamber_pressure)
    _spool = numba.njit(cache=True)(spool_step)
    _flows = numba.njit(cache=True)(land_flows)
    _SIG = types.float64(types.voidptr, types.voidptr, types.int32)


def available() -> bool:
    return numba is not None


def supports(plant) -> bool:
    """The compiled path covers constant bulk modulus (the default) with or without spool."""
    return numba is not None and plant.constant_modulus


# One table of pointers and one of parameters at fixed addresses: the callbacks are
# compiled once per process against them, and binding a (plant, data) pair just
# fills the tables.  Hence one native plant at a time (the Python path serves the rest).
_PTRS = np.zeros(7, dtype=np.uint64)      # act, act_dot, qpos, qvel, ctrl, state, qacc
_INTS = np.zeros(10, dtype=np.int64)      # na, nq, nv, nu, aid, act_adr, qpos_adr, dof_adr, spool
_PARAMS = np.zeros(24)                    # dt, A1, A2, L, L0, k, p_cr, p_S, p_0, leak, floor,
#                                           underlap, E, spool a00 a01 a10 a11 b0 b1, θ
_STATE = np.zeros(len(STATE_FIELDS))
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
        par = numba.carray(_as_pointer(PARAMS), (24,), np.float64)
        act = numba.carray(_as_pointer(ptrs[0]), (ints[0],), np.float64)
        act_dot = numba.carray(_as_pointer(ptrs[1]), (ints[0],), np.float64)
        qpos = numba.carray(_as_pointer(ptrs[2]), (ints[1],), np.float64)
        qvel = numba.carray(_as_pointer(ptrs[3]), (ints[2],), np.float64)
        ctrl = numba.carray(_as_pointer(ptrs[4]), (ints[3],), np.float64)
        st = numba.carray(_as_pointer(ptrs[5]), (6,), np.float64)
        qacc = numba.carray(_as_pointer(ptrs[6]), (ints[2],), np.float64)
        A = ints[5]
        dt, A1, A2, L, L0 = par[0], par[1], par[2], par[3], par[4]
        k, pc, ps, pt, leak, floor, ul, E, theta = (par[5], par[6], par[7], par[8], par[9],
                                                    par[10], par[11], par[12], par[19])
        p1 = act[A]
        p2 = act[A + 1]
        vel = qvel[ints[7]] + dt * qacc[ints[7]]        # mid-step motion (plant.py)
        s = qpos[ints[6]] + 0.5 * dt * vel
        u = ctrl[ints[4]]
        u = 1.0 if u > 1.0 else (-1.0 if u < -1.0 else u)
        if ints[8]:
            x = act[A + 2]
            xd = act[A + 3]
            xn, xdn = _spool(x, xd, u, par[13], par[14], par[15], par[16], par[17], par[18])
            act_dot[A + 2] = (xn - x) / dt
            act_dot[A + 3] = (xdn - xd) / dt
            x_open = xn
        else:
            x_open = u
        fwd = x_open + ul
        fwd = fwd if fwd > 0.0 else 0.0
        back = ul - x_open
        back = back if back > 0.0 else 0.0
        v1 = A1 * (L0 + s)
        v2 = A2 * (L + L0 - s)
        p1n = _implicit(p1, dt, E / v1, k, pc, fwd, back, ps, pt, leak, leak * p2 - A1 * vel,
                        floor, 1e-6, 40, theta)
        p2n = _implicit(p2, dt, E / v2, k, pc, back, fwd, ps, pt, leak, leak * p1 + A2 * vel,
                        floor, 1e-6, 40, theta)
        if p1n <= floor or p2n <= floor:
            st[5] += 1.0
        act_dot[A] = (p1n - p1) / dt
        act_dot[A + 1] = (p2n - p2) / dt
        q1a, q2a = _flows(fwd, back, p1, p2, k, pc, ps, pt)
        q1b, q2b = _flows(fwd, back, p1n, p2n, k, pc, ps, pt)
        st[0] = p1 * A1 - p2 * A2
        st[1] = 0.5 * (q1a + q1b)
        st[2] = 0.5 * (q2a + q2b)
        st[3] = leak * 0.5 * (p1 + p1n - p2 - p2n)
        st[4] = x_open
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
    spool = list(plant._spool_coef) if plant.act_num == 4 else [0.0] * 6
    _PARAMS[:] = [plant.dt, plant.A1, plant.A2, plant.L, plant.L0, plant.k, plant.p_cr,
                  plant.p_supply, plant.p_tank, plant.leak, plant.p_floor, plant.underlap,
                  plant.fluid.bulk_modulus, *spool, plant.theta, 0.0, 0.0, 0.0, 0.0]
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
