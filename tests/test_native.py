"""MuJoCo's C step called from compiled code (bbw_mj.rig.native) equals mujoco.mj_step."""

from __future__ import annotations

import mujoco
import numpy as np

from bbw_mj.rig.native import function_address, step_n
from bbw_mj.rig.plant import HydraulicCylinder, hydraulics_installed
from bbw_mj.rig.spec import build_model


def _run(testbed, native: bool, n: int = 3000):
    model = build_model(testbed)
    data = mujoco.MjData(model)
    plant = HydraulicCylinder(model, testbed)
    with hydraulics_installed(plant, data=data):
        mujoco.mj_resetDataKeyframe(model, data, 0)
        mujoco.mj_forward(model, data)
        data.ctrl[plant.actuator_id] = 0.3
        if native:
            step_n(np.uint64(function_address("mj_step")), np.uint64(model._address),
                   np.uint64(data._address), n)
        else:
            mujoco.mj_step(model, data, nstep=n)
    return data, model


def test_compiled_call_of_mj_step_is_bit_identical(reference_testbed):
    (a, model), (b, _) = _run(reference_testbed, False), _run(reference_testbed, True)
    assert a.time == b.time and a.time > 0.0
    for name in ("qpos", "qvel", "act", "qacc", "sensordata"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(b.qpos, model.key_qpos[0])         # the valve moved it


def test_function_address_names_the_library_symbols():
    assert function_address("mj_step") != function_address("mj_step1") != 0


def test_embedded_fields_are_found_and_shared(reference_testbed):
    import ctypes

    from bbw_mj.rig.native import disableflags_address, warning_number_address
    model = build_model(reference_testbed)
    data = mujoco.MjData(model)
    flags = model.opt.disableflags
    address = disableflags_address(model)
    assert ctypes.c_int32.from_address(address).value == flags
    ctypes.c_int32.from_address(address).value = flags | 4
    assert model.opt.disableflags == flags | 4          # the same memory
    model.opt.disableflags = flags
    seen = set()
    for w in range(len(data.warning)):
        a = warning_number_address(data, w)
        ctypes.c_int32.from_address(a).value = 40 + w
        assert data.warning[w].number == 40 + w and a not in seen
        seen.add(a)


def test_efc_rows_read_through_the_struct(reference_testbed):
    """The seal friction summed from the efc rows located in mjData (compiled) equals
    the sum over the bindings' efc arrays, step after step."""
    from bbw_mj.rig.accessor import _FRICTION_DOF, Rig
    model = build_model(reference_testbed)
    data = mujoco.MjData(model)
    rig = Rig(model, data, reference_testbed)
    plant = HydraulicCylinder(model, reference_testbed)
    with hydraulics_installed(plant, data=data):
        rig.reset_to_rest()
        dry = set()
        for k in range(200):
            data.ctrl[plant.actuator_id] = -0.3 if k < 100 else 0.25
            rig.apply_pad_force(100.0 + k)
            mujoco.mj_step(model, data, nstep=10)
            n, dof = data.nefc, rig.index.piston_dof
            want = float(data.qfrc_damper[dof]) + sum(
                f for t, i, f in zip(data.efc_type[:n], data.efc_id[:n], data.efc_force[:n])
                if t == _FRICTION_DOF and i == dof)
            assert rig.seal_friction() == want
            dry.add(want != float(data.qfrc_damper[dof]))
    assert True in dry             # the dry-friction row carried force
