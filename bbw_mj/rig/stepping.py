"""The rig's physics as the loop sees it: one opaque handle and compiled functions on it.

:meth:`bbw_mj.rig.accessor.Rig.physics` gathers, once per run, everything the
compiled functions below need about a model, its data and its plant into one
tuple (``physics``, :func:`physics_of`).  The sample loop (compiled chunk or
Python driver) passes it through unopened: how MuJoCo is stepped and where the
hydraulics run is this module's business alone.

Each physics step is MuJoCo's step split in two, through the published C API
(``mj_step1``, ``mj_step2`` of the bindings' own library): between the halves the
compiled hydraulic step (:func:`bbw_mj.rig.plant_native.hydraulics_update`) reads
the state at the step's start and writes the piston force and the new chamber
pressures (:mod:`bbw_mj.rig.plant`); after the second half their rates go into
``act_dot``.  No MuJoCo callback is installed.

- :func:`step_period` — ``n_steps`` physics steps, MuJoCo's sensors computed in the
  last one only;
- :func:`forward` — ``mj_forward`` with the hydraulics' force of the state now;
- :func:`seal_friction` — the seal friction of the last step, N;
- :func:`state_check` — STATE_OK or the code of a non-physical state
  (:func:`state_code`).

The compiled readers they use (:func:`seal_friction_force`, :func:`state_code`,
also re-exported by :mod:`bbw_mj.rig.accessor`) live here too.
"""

from __future__ import annotations

import math

import mujoco
import numba
import numpy as np

from bbw_mj.jit import jit
from bbw_mj.rig.native import (EFC_FORCE, EFC_ID, EFC_N, EFC_TYPE, as_pointer, call_model_data,
                               disableflags_address, efc_addresses, function_address, handles)
from bbw_mj.rig.plant_native import hydraulics_update, write_rates

#: Slots of ``physics[0]`` (uint64): MuJoCo's C functions mj_step1, mj_step2, mj_forward,
#: the mjModel* and mjData*, the address of the model's disable flags.
(P_MJ_STEP1, P_MJ_STEP2, P_MJ_FORWARD, P_MODEL, P_DATA, P_DISABLEFLAGS,
 N_POINTERS) = range(7)
#: Slots of ``physics[1]`` (int64): disable flags with and without MuJoCo's sensors,
#: the piston's qpos and dof, the first chamber activation.
(P_FLAGS, P_FLAGS_NO_SENSORS, P_PISTON_QPOS, P_PISTON_DOF, P_ACT, N_INDICES) = range(6)
#: Slots of ``physics[2]`` (float64): the physical state's bounds (Rig.check_state).
P_P_MAX, P_S_HI, N_BOUNDS = range(3)


_FRICTION_DOF = int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)

#: MuJoCo warnings after which it has reset or clamped the state: a divergence.
_FATAL_WARNINGS = tuple(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQACC,
                                         mujoco.mjtWarning.mjWARN_BADQPOS,
                                         mujoco.mjtWarning.mjWARN_BADQVEL,
                                         mujoco.mjtWarning.mjWARN_BADCTRL))


#: Codes of :func:`state_code` beyond the fatal warnings (0 … len(_FATAL_WARNINGS) − 1).
STATE_OK = -1
STATE_NONFINITE = len(_FATAL_WARNINGS)
STATE_PRESSURE = STATE_NONFINITE + 1
STATE_STROKE = STATE_NONFINITE + 2
STATE_SPEED = STATE_NONFINITE + 3


@jit
def seal_friction_force(efc, qfrc_damper, dof):
    """Seal friction on the piston along +s_k in the last step, N (eq. 3 in the plant):
    joint damping plus the frictionloss constraint force of ``dof`` (efc rows read
    through the addresses of :func:`bbw_mj.rig.native.efc_addresses`)."""
    force = qfrc_damper[dof]
    n = numba.carray(as_pointer(efc[EFC_N]), (1,), np.int32)[0]
    if n > 0:
        heads = numba.carray(as_pointer(efc[EFC_TYPE]), (1,), np.uint64)
        types = numba.carray(as_pointer(heads[0]), (n,), np.int32)
        heads = numba.carray(as_pointer(efc[EFC_ID]), (1,), np.uint64)
        ids = numba.carray(as_pointer(heads[0]), (n,), np.int32)
        heads = numba.carray(as_pointer(efc[EFC_FORCE]), (1,), np.uint64)
        forces = numba.carray(as_pointer(heads[0]), (n,), np.float64)
        for i in range(n):
            if types[i] == _FRICTION_DOF and ids[i] == dof:
                force += forces[i]
    return force


@jit
def state_code(warnings, act, qpos, qvel, a, sq, sd, p_max, s_hi):
    """STATE_OK, or why the state is not physical: the index of a fatal MuJoCo warning
    whose counter (``warnings``: int32 addresses) is set, STATE_NONFINITE,
    STATE_PRESSURE (above p_max Pa), STATE_STROKE (beyond the stroke ± 1 mm) or
    STATE_SPEED (above 100 m/s)."""
    for i in range(warnings.shape[0]):
        if numba.carray(as_pointer(warnings[i]), (1,), np.int32)[0]:
            return i
    p1, p2 = act[a], act[a + 1]
    s, v = qpos[sq], qvel[sd]
    # A sum is finite only if every term is (an overflow to inf is a divergence too).
    # The other coordinates need no check: MuJoCo resets a non-finite qpos or qvel
    # and raises one of the warnings.
    if not math.isfinite(p1 + p2 + s + v):
        return STATE_NONFINITE
    if p1 > p_max or p2 > p_max:
        return STATE_PRESSURE
    if not (-1e-3 <= s <= s_hi):
        return STATE_STROKE
    if abs(v) > 100.0:
        return STATE_SPEED
    return STATE_OK


def physics_of(model, data, plant, warnings=None, efc=None, p_max: float = np.inf,
               s_hi: float = np.inf) -> tuple:
    """The handle of this module for ``model``, ``data`` and their ``plant``
    (:class:`bbw_mj.rig.plant.HydraulicCylinder`, one the compiled step serves), with
    the addresses of the fatal warnings' counters and of the constraint rows
    (:mod:`bbw_mj.rig.native`; default: none, and ``data``'s) and the physical bounds
    (pressure Pa, stroke end m) of :func:`state_check`."""
    if warnings is None:
        warnings = np.zeros(0, dtype=np.uint64)
    if efc is None:
        efc = efc_addresses(model, data)
    pointers = np.zeros(N_POINTERS, dtype=np.uint64)
    pointers[P_MJ_STEP1] = function_address("mj_step1")
    pointers[P_MJ_STEP2] = function_address("mj_step2")
    pointers[P_MJ_FORWARD] = function_address("mj_forward")
    pointers[P_MODEL], pointers[P_DATA] = handles(model, data)
    pointers[P_DISABLEFLAGS] = disableflags_address(model)
    indices = np.zeros(N_INDICES, dtype=np.int64)
    flags = int(model.opt.disableflags)
    indices[P_FLAGS] = flags
    indices[P_FLAGS_NO_SENSORS] = flags | int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    indices[P_PISTON_QPOS], indices[P_PISTON_DOF] = plant.qpos_adr, plant.dof_adr
    indices[P_ACT] = plant.act_adr
    bounds = np.zeros(N_BOUNDS)
    bounds[P_P_MAX], bounds[P_S_HI] = p_max, s_hi
    # (the loop of bbw_mj.loop.compiled still reads qvel as physics[7])
    return (pointers, indices, bounds, warnings, efc,
            data.act, data.qpos, data.qvel, data.qfrc_damper, data.qacc, data.ctrl,
            plant.constants, plant.indices, plant.state, data.act_dot)


@jit
def _write_int32(address, value):
    """Store ``value`` in the int32 at ``address`` (here: mjModel's disable flags)."""
    numba.carray(as_pointer(address), (1,), np.int32)[0] = value


@jit
def _steps(physics, n_steps, sensors_last_only):
    pointers, indices = physics[0], physics[1]
    step1, step2 = pointers[P_MJ_STEP1], pointers[P_MJ_STEP2]
    model, data = pointers[P_MODEL], pointers[P_DATA]
    # The arrays once (a handle passed on whole to each call costs ~0.15 µs).
    act, qpos, qvel, qacc, ctrl = physics[5], physics[6], physics[7], physics[9], physics[10]
    constants, plant, state, act_dot = physics[11], physics[12], physics[13], physics[14]
    skip = sensors_last_only and n_steps > 1
    if skip:
        _write_int32(pointers[P_DISABLEFLAGS], indices[P_FLAGS_NO_SENSORS])
    for i in range(n_steps):
        if skip and i == n_steps - 1:
            _write_int32(pointers[P_DISABLEFLAGS], indices[P_FLAGS])
        call_model_data(step1, model, data)
        rates = hydraulics_update(constants, plant, state, act, qpos, qvel, qacc, ctrl, True)
        call_model_data(step2, model, data)
        write_rates(plant, act_dot, rates)


@jit
def step_period(physics, n_steps):
    """``n_steps`` (≥ 1) physics steps of the rig; MuJoCo's sensors in the last one only.
    Each: ``mj_step1``, the hydraulic step, ``mj_step2``, the rates into act_dot."""
    _steps(physics, n_steps, True)


@jit
def steps_with_sensors(physics, n_steps):
    """``n_steps`` physics steps with MuJoCo's sensors computed in each (as ``mj_step``
    does; for measurements of the step's cost)."""
    _steps(physics, n_steps, False)


@jit
def forward(physics):
    """``mj_forward`` with the hydraulics: the force of the state now (the plant's values
    of this evaluation kept in its state), nothing advanced."""
    pointers = physics[0]
    rates = hydraulics_update(physics[11], physics[12], physics[13], physics[5], physics[6],
                              physics[7], physics[9], physics[10], False)
    call_model_data(pointers[P_MJ_FORWARD], pointers[P_MODEL], pointers[P_DATA])
    write_rates(physics[12], physics[14], rates)


@jit
def seal_friction(physics):
    """Seal friction on the piston along +s_k in the last step, N (eq. 3 in the plant)."""
    return seal_friction_force(physics[4], physics[8], physics[1][P_PISTON_DOF])


@jit
def state_check(physics):
    """STATE_OK, or the :func:`state_code` of the rig's state now."""
    indices, bounds = physics[1], physics[2]
    return state_code(physics[3], physics[5], physics[6], physics[7], indices[P_ACT],
                      indices[P_PISTON_QPOS], indices[P_PISTON_DOF], bounds[P_P_MAX],
                      bounds[P_S_HI])


@jit
def _step_period_of(pointers, indices, bounds, warnings, efc, act, qpos, qvel, qfrc_damper,
                    qacc, ctrl, constants, plant_indices, plant_state, act_dot, n_steps):
    """:func:`step_period` on the handle's parts (numba types separate arrays from Python
    at a fraction of the cost of a tuple of them)."""
    step_period((pointers, indices, bounds, warnings, efc, act, qpos, qvel, qfrc_damper, qacc,
                 ctrl, constants, plant_indices, plant_state, act_dot), n_steps)


@jit
def _forward_of(pointers, indices, bounds, warnings, efc, act, qpos, qvel, qfrc_damper,
                qacc, ctrl, constants, plant_indices, plant_state, act_dot):
    forward((pointers, indices, bounds, warnings, efc, act, qpos, qvel, qfrc_damper, qacc,
             ctrl, constants, plant_indices, plant_state, act_dot))


def stepper(physics, plant, data):
    """From Python: a function of ``n_steps`` (≥ 1) that runs that many physics steps,
    MuJoCo's sensors in the last one only — :func:`step_period` on ``physics`` where the
    compiled step serves ``plant`` (``physics`` None otherwise: the Python hydraulic step,
    the same split)."""
    if physics is not None:
        def step(n_steps: int) -> None:
            _step_period_of(*physics, n_steps)
        return step
    opt = plant.model.opt

    def step_python(n_steps: int) -> None:
        if n_steps > 1:
            flags = int(opt.disableflags)
            opt.disableflags = flags | int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
            try:
                plant.step(data, n_steps - 1)
            finally:
                opt.disableflags = flags
        plant.step(data, 1)
    return step_python


def run_steps(physics, plant, data, n_steps: int) -> None:
    """From Python: ``n_steps`` physics steps (:func:`stepper`, once)."""
    stepper(physics, plant, data)(n_steps)


def run_forward(physics, plant, data) -> None:
    """From Python: :func:`forward` on ``physics``, or the Python plant's forward."""
    if physics is not None:
        _forward_of(*physics)
    else:
        plant.forward(data)
