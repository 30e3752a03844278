"""The hydraulic plant's step in compiled code: :mod:`bbw_mj.rig.plant`'s update at C speed.

In Python the plant's per-step update costs about three times MuJoCo's own step.
:func:`hydraulics_update` runs the same function,
:func:`bbw_mj.physics.hydraulics.hydraulic_step` (eqs. (2), (6), (7)), compiled
with :func:`bbw_mj.jit.jit`, on the MjData arrays (numpy views the caller passes)
and the plant's own arrays, so the two paths give bit-identical runs.
:mod:`bbw_mj.rig.stepping` calls it between ``mj_step1`` and ``mj_step2``; it
serves the constant bulk modulus (the default), with or without spool.
"""

from __future__ import annotations

try:
    import numba  # noqa: F401
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

from bbw_mj.rig.plant_layout import (H_ACT, H_DOF, H_FORCE, H_QPOS, H_SPOOL, H_VALVE,
                                     S_CAVITATION, S_FORCE, S_OPENING, S_Q1, S_Q2, S_Q_LEAK)

if numba is not None:
    from bbw_mj.jit import jit
    from bbw_mj.physics import hydraulics

    # hydraulic_step's helpers are jitable (bbw_mj.jit.jitable): compiled inline.
    _step = jit(hydraulics.hydraulic_step)

    @jit
    def hydraulics_update(c, idx, state, act, qpos, qvel, qacc, ctrl, advance):
        """One :func:`~bbw_mj.physics.hydraulics.hydraulic_step` on the state now: the
        step's values into ``state`` (plant_layout.STATE_FIELDS), its force into the
        piston-force ctrl and, with ``advance``, the new activations act + act_dot·dt
        (the Euler update MuJoCo applies to activations, in its order of operations).
        ``c``: the constants (hydraulics.step_constants); ``idx``: plant_layout.H_*.
        Returns the rates (dp1, dp2, dx, dxd) for :func:`write_rates`."""
        a, sq, sd = idx[H_ACT], idx[H_QPOS], idx[H_DOF]
        spool = idx[H_SPOOL] != 0
        x = act[a + 2] if spool else 0.0
        xd = act[a + 3] if spool else 0.0
        (dp1, dp2, dx, dxd, force, q1, q2, q_leak, opening, cavitated) = _step(
            c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9], c[10], c[11],
            c[12], c[13], c[14], c[15], c[16], c[17], c[18], c[19], c[20], c[21], c[22],
            c[23], c[24], c[25],
            act[a], act[a + 1], x, xd, qpos[sq], qvel[sd], qacc[sd], ctrl[idx[H_VALVE]])
        ctrl[idx[H_FORCE]] = force
        if advance:
            dt = c[0]
            act[a] = act[a] + dp1 * dt
            act[a + 1] = act[a + 1] + dp2 * dt
            if spool:
                act[a + 2] = x + dx * dt
                act[a + 3] = xd + dxd * dt
        if cavitated:
            state[S_CAVITATION] += 1.0
        state[S_FORCE] = force
        state[S_Q1] = q1
        state[S_Q2] = q2
        state[S_Q_LEAK] = q_leak
        state[S_OPENING] = opening
        return dp1, dp2, dx, dxd

    @jit
    def write_rates(idx, act_dot, rates):
        """The rates of :func:`hydraulics_update` into ``act_dot`` (after MuJoCo's stage that
        computes act_dot, so that it reads as MuJoCo's own activation derivative)."""
        a = idx[H_ACT]
        act_dot[a] = rates[0]
        act_dot[a + 1] = rates[1]
        if idx[H_SPOOL] != 0:
            act_dot[a + 2] = rates[2]
            act_dot[a + 3] = rates[3]


def available() -> bool:
    """numba is importable (the compiled step exists)."""
    return numba is not None


def supports(plant) -> bool:
    """The compiled step serves ``plant``: numba importable and a constant bulk modulus
    (entrained air runs in Python)."""
    return numba is not None and plant.constant_modulus
