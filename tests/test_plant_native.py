"""The compiled hydraulic step gives bit-identical runs to the Python one."""

from __future__ import annotations

import numpy as np
import pytest

from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.presets import realistic
from bbw_mj.params.scenarios import BUILTIN
from bbw_mj.rig import plant_native
from bbw_mj.controllers.feedback_linearization import FeedbackLinearizingController

pytestmark = pytest.mark.skipif(not plant_native.available(), reason="numba not installed")


@pytest.mark.parametrize("setting", ["ideal", "realistic-with-spool"])
def test_native_equals_python(reference_testbed, monkeypatch, setting):
    prof = load_feel_profile("conventional")
    if setting == "ideal":
        plant, model, sensors = reference_testbed, reference_testbed, None
    else:
        st = realistic(reference_testbed)
        plant, model, sensors = st.plant, st.controller_model, st.sensors
    runs = []
    for native in ("1", "0"):
        monkeypatch.setenv("BBW_MJ_NATIVE", native)
        runs.append(simulate(plant, prof, BUILTIN["panic-stop"], FeedbackLinearizingController(model, 1e-4),
                             duration=0.12, sensors=sensors))
    a, b = runs
    for name in a.channels:
        assert np.array_equal(a[name], b[name]), name
    assert a.cavitation_steps == b.cavitation_steps


def test_native_not_used_for_air(reference_testbed, monkeypatch):
    from bbw_mj.rig.plant import HydraulicCylinder
    from bbw_mj.rig.spec import build_model
    tb_air = reference_testbed.replace(**{"fluid.air_fraction": 0.01})
    assert not plant_native.supports(HydraulicCylinder(build_model(tb_air), tb_air))
    assert plant_native.supports(HydraulicCylinder(build_model(reference_testbed), reference_testbed))
    assert not HydraulicCylinder(build_model(tb_air), tb_air).native
    monkeypatch.setenv("BBW_MJ_NATIVE", "0")
    assert not HydraulicCylinder(build_model(reference_testbed), reference_testbed).native


@pytest.mark.parametrize("spool", [False, True])
def test_compiled_update_equals_python_advance(reference_testbed, spool):
    """hydraulics_update writes what HydraulicCylinder.advance writes (activations, the
    force's ctrl, the plant's state), bit for bit, state after state."""
    import mujoco

    from bbw_mj.rig.plant import HydraulicCylinder
    from bbw_mj.rig.spec import build_model
    tb = reference_testbed.replace(**{"valve.spool_dynamics": spool})
    model = build_model(tb)
    plant = HydraulicCylinder(model, tb)
    a, b = mujoco.MjData(model), mujoco.MjData(model)
    rng = np.random.default_rng(3)
    state_b = np.zeros_like(plant.state)
    for k in range(300):
        for d in (a, b):
            rng_k = np.random.default_rng(k)
            d.act[:] = rng_k.uniform(-1e5, 150e5, model.na)
            if spool:
                d.act[plant.act_adr + 2:] = rng_k.uniform(-1.2, 1.2, 2)
            d.qpos[plant.qpos_adr] = rng_k.uniform(0.0, 0.055)
            d.qvel[plant.dof_adr] = rng_k.uniform(-1.0, 1.0)
            d.qacc[plant.dof_adr] = rng_k.uniform(-1e3, 1e3)
            d.ctrl[plant.actuator_id] = rng_k.uniform(-1.5, 1.5)
        advance = bool(rng.integers(2))
        want = plant.advance(a, advance)
        got = plant_native.hydraulics_update(plant.constants, plant.indices, state_b, b.act,
                                             b.qpos, b.qvel, b.qacc, b.ctrl, advance)
        assert np.array_equal(want, got), k
        assert np.array_equal(a.act, b.act) and np.array_equal(a.ctrl, b.ctrl), k
        assert np.array_equal(plant.state, state_b), k
    assert plant.state[-1] > 0                      # some steps cavitated


@pytest.mark.parametrize("air", [0.0, 0.02])
@pytest.mark.parametrize("spool", [False, True])
def test_compiled_step_equals_python_step(reference_testbed, air, spool):
    """The jitted hydraulic_step is the Python one, bit for bit (entrained air included,
    which only the Python plant step uses today)."""
    from bbw_mj.physics import hydraulics as hy
    tb = reference_testbed.replace(**{"fluid.air_fraction": air, "valve.underlap": 0.01,
                                      "friction.leakage": 1e-12})
    coef = (0.95, 9e-6, -800.0, 0.9, 0.05, 800.0) if spool else None
    consts = hy.step_constants(tb.cylinder, tb.valve, tb.fluid, tb.friction, 1e-5, 0.5, coef)
    from bbw_mj.rig.plant_layout import N_CONSTANTS
    assert len(consts) == N_CONSTANTS
    rng = np.random.default_rng(11)
    cavitated = 0
    for _ in range(500):
        state = (*rng.uniform(-1e5, 150e5, 2), *rng.uniform(-1.2, 1.2, 2),
                 rng.uniform(0.0, 0.055), rng.uniform(-1.0, 1.0), rng.uniform(-1e3, 1e3),
                 rng.uniform(-1.5, 1.5))
        want = hy.hydraulic_step(*consts, *state)
        got = plant_native._step(*consts, *state)
        assert np.array_equal(np.array(got[:9]), np.array(want[:9])) and got[9] == want[9]
        cavitated += want[9]
    assert cavitated > 0
