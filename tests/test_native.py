"""MuJoCo's C API from compiled code (bbw_mj.rig.native, bbw_mj.rig.stepping) and the
published struct layout it reads (bbw_mj.rig.layout), against the bindings' own values."""

from __future__ import annotations

import ctypes
import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

from bbw_mj.rig import layout, stepping
from bbw_mj.rig.accessor import Rig
from bbw_mj.rig.native import function_address, handles, step_n
from bbw_mj.rig.plant import HydraulicCylinder
from bbw_mj.rig.spec import build_model


def test_compiled_call_of_mj_step_is_bit_identical(reference_testbed):
    """step_n (the C mj_step called from compiled code) equals mujoco.mj_step."""
    model = build_model(reference_testbed)
    runs = []
    for native in (False, True):
        data = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, data, 0)
        data.xfrc_applied[model.body("pad").id, 0] = 150.0
        if native:
            step_n(np.uint64(function_address("mj_step")), *map(np.uint64, handles(model, data)),
                   3000)
        else:
            mujoco.mj_step(model, data, nstep=3000)
        runs.append(data)
    a, b = runs
    assert a.time == b.time and a.time > 0.0
    for name in ("qpos", "qvel", "act", "qacc", "sensordata"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(b.qpos, model.key_qpos[0])         # the push moved it


@pytest.mark.parametrize("spool", [False, True])
def test_compiled_split_step_equals_the_bindings(reference_testbed, monkeypatch, spool):
    """stepping's mj_step1 → compiled hydraulics → mj_step2 equals the Python plant's
    mujoco.mj_step1 → advance → mujoco.mj_step2, bit for bit."""
    tb = reference_testbed.replace(**{"valve.spool_dynamics": spool})
    model = build_model(tb)
    runs = []
    for native in ("1", "0"):
        monkeypatch.setenv("BBW_MJ_NATIVE", native)
        data = mujoco.MjData(model)
        rig = Rig(model, data, tb)
        assert rig.plant.native == (native == "1")
        rig.reset_to_rest()
        data.ctrl[rig.plant.actuator_id] = 0.3
        for _ in range(300):
            rig.step_period(10)
        runs.append((data, rig.plant))
    (a, pa), (b, pb) = runs
    for name in ("qpos", "qvel", "act", "qacc", "ctrl", "sensordata"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(pa.state, pb.state)
    assert a.time == pytest.approx(0.03)


def test_function_address_names_the_library_symbols():
    assert len({function_address(n) for n in ("mj_step", "mj_step1", "mj_step2", "mj_forward")}) == 4
    assert 0 not in {function_address("mj_step1")}


def test_layout_matches_the_bindings(reference_testbed):
    """Every pointer field of mjData and mjModel the bindings expose as an array holds that
    array's address at its published offset; sizes and options read back."""
    model = build_model(reference_testbed)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    m, d = handles(model, data)
    for obj, base, struct in ((data, d, "mjData"), (model, m, "mjModel")):
        checked = 0
        for name, ctype in layout._layout()[struct]._fields_:
            value = getattr(obj, name, None)
            if ctype is ctypes.c_void_p and isinstance(value, np.ndarray) and value.size:
                held = ctypes.c_void_p.from_address(base + layout.offset(struct, name)).value
                if held is None:          # not allocated in C (the bindings show zeros)
                    continue
                assert held == value.ctypes.data, f"{struct}.{name}"
                checked += 1
        assert checked > 50
    assert ctypes.c_int.from_address(d + layout.offset("mjData", "nefc")).value == data.nefc > 0
    for name in ("nq", "nv", "nu", "na", "nsensordata"):
        assert ctypes.c_int64.from_address(m + layout.offset("mjModel", name)).value \
            if layout.field_type("mjModel", name) is ctypes.c_int64 else \
            ctypes.c_int.from_address(m + layout.offset("mjModel", name)).value == getattr(model, name)
    assert ctypes.c_double.from_address(m + layout.offset("mjModel", "opt.timestep")).value \
        == model.opt.timestep
    assert ctypes.c_double.from_address(d + layout.offset("mjData", "time")).value == data.time


def test_disable_flags_and_warnings_at_their_offsets(reference_testbed):
    """Writing the disable flags through their address is seen by the bindings; each
    warning counter set through data.warning[i].number is read at its own address."""
    from bbw_mj.rig.native import disableflags_address, warning_addresses
    model = build_model(reference_testbed)
    data = mujoco.MjData(model)
    flags = model.opt.disableflags
    address = disableflags_address(model)
    ctypes.c_int32.from_address(address).value = flags | 4
    assert model.opt.disableflags == flags | 4          # the same memory
    model.opt.disableflags = flags
    n = len(data.warning)
    for w in range(n):
        data.warning[w].number = 40 + w
    addresses = warning_addresses(model, data, range(n))
    assert len(set(addresses.tolist())) == n
    assert [ctypes.c_int32.from_address(int(a)).value for a in addresses] == [40 + w for w in range(n)]


def test_layout_refuses_what_it_does_not_understand():
    structs, values = {}, {"mjN": 3}
    with pytest.raises(layout.LayoutError, match="unknown type 'mjtMystery'"):
        layout._struct_type("s", "int a; mjtMystery b;", structs, values)
    with pytest.raises(layout.LayoutError, match="preprocessor"):
        layout._struct_type("s", "int a;\n#ifdef X\n int b;\n#endif\n int c;", structs, values)
    with pytest.raises(layout.LayoutError, match="unknown 'mjNOPE'"):
        layout._struct_type("s", "int a[mjNOPE];", structs, values)
    with pytest.raises(layout.LayoutError, match="cannot read"):
        layout._struct_type("s", "void (*callback)(int);", structs, values)
    assert ctypes.sizeof(layout._struct_type("s", "char a; double b[mjN];", structs, values)) == 32
    with pytest.raises(layout.LayoutError, match="no field 'bogus'"):
        layout.offset("mjData", "bogus")
    with pytest.raises(layout.LayoutError, match="out of range"):
        layout.offset("mjData", f"warning[{len(mujoco.MjData(mujoco.MjModel.from_xml_string('<mujoco/>')).warning)}].number")


def test_wrong_layout_is_refused(reference_testbed, monkeypatch):
    """A header that placed a field elsewhere is caught by the value check."""
    model = build_model(reference_testbed)
    data = mujoco.MjData(model)
    real = layout.offset
    monkeypatch.setattr(layout, "offset", lambda s, p: real(s, p) + (8 if p == "qvel" else 0))
    with pytest.raises(layout.LayoutError, match="mjData.qvel"):
        Rig(model, data, reference_testbed)


def test_address_attribute_used_in_one_function():
    """The bindings' private ``_address`` is read in native.handles only."""
    root = Path(__file__).resolve().parent.parent
    hits = [(p.relative_to(root).as_posix(), n) for p in sorted((root / "bbw_mj").rglob("*.py"))
            + sorted((root / "controllers").rglob("*.py"))
            for n, line in enumerate(p.read_text().splitlines(), 1)
            if re.search(r"\._address\b", line)]
    assert [p for p, _ in hits] == ["bbw_mj/rig/native.py"] and len(hits) == 1, hits


def test_efc_rows_read_through_the_struct(reference_testbed):
    """The seal friction summed from the efc rows read through mjData (compiled) equals
    the sum over the bindings' efc arrays, step after step."""
    from bbw_mj.rig.accessor import _FRICTION_DOF
    model = build_model(reference_testbed)
    data = mujoco.MjData(model)
    rig = Rig(model, data, reference_testbed)
    plant = rig.plant
    rig.reset_to_rest()
    dry = set()
    physics = rig.physics()
    for k in range(200):
        data.ctrl[plant.actuator_id] = -0.3 if k < 100 else 0.25
        rig.apply_pad_force(100.0 + k)
        rig.step_period(10)
        n, dof = data.nefc, rig.index.piston_dof
        want = float(data.qfrc_damper[dof]) + sum(
            f for t, i, f in zip(data.efc_type[:n], data.efc_id[:n], data.efc_force[:n])
            if t == _FRICTION_DOF and i == dof)
        assert rig.seal_friction() == want == stepping.seal_friction(physics)
        dry.add(want != float(data.qfrc_damper[dof]))
    assert True in dry             # the dry-friction row carried force
