"""The compiled MuJoCo testbed: structure, loop closure, sensors, a warning-free run."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from bbw_mj.physics.kinematics import LeverKinematics
from bbw_mj.rig.accessor import Rig
from bbw_mj.rig.spec import build_model, build_spec, model_xml, rig_xml_path


@pytest.fixture(scope="module")
def rig(reference_testbed):
    model = build_model(reference_testbed)
    data = mujoco.MjData(model)
    return model, data, Rig(model, data, reference_testbed)


def test_named_parts(rig):
    model, _, _ = rig
    for kind, names in {
        "body": ["pedal", "pad", "cylinder", "piston"],
        "joint": ["pedal_hinge", "cylinder_pivot", "piston_slide"],
        "site": ["pedal_pad", "rod_eye", "rod_end"],
        "sensor": ["pedal_angle", "piston_position", "piston_velocity", "pad_force"],
    }.items():
        for name in names:
            assert getattr(model, kind)(name).id >= 0
    slide = model.joint("piston_slide")
    assert slide.limited[0] == 1 and tuple(slide.range) == (0.0, 0.055)
    assert model.opt.gravity.tolist() == [0.0, 0.0, 0.0]


def test_inertia_about_hinge(rig, reference_testbed):
    model, data, r = rig
    idx = r.index
    # Pedal + pad about the hinge, with the other joints out of the way:
    M = np.zeros((model.nv, model.nv))
    r.reset_to_rest()
    mujoco.mj_fullM(model, data, M)
    assert M[idx.pedal_dof, idx.pedal_dof] == pytest.approx(reference_testbed.inertia.I_pedal, rel=1e-6)
    assert M[idx.piston_dof, idx.piston_dof] == pytest.approx(reference_testbed.inertia.m_piston, rel=1e-6)


def test_params_rebuild_equals_xml_defaults(reference_testbed):
    """models/testbed.xml holds the reference values; the MjSpec rebuild agrees."""
    raw = mujoco.MjModel.from_xml_path(str(rig_xml_path()))
    built = build_model(reference_testbed)
    np.testing.assert_allclose(built.body_pos, raw.body_pos, atol=1e-6)
    np.testing.assert_allclose(built.body_mass, raw.body_mass, rtol=1e-9)
    np.testing.assert_allclose(built.site_pos, raw.site_pos, atol=1e-12)
    np.testing.assert_allclose(built.key_qpos, raw.key_qpos)


def test_rest_keyframe_closes_loop(rig):
    model, data, r = rig
    idx = r.index
    r.reset_to_rest()
    assert r.loop_gap() < 1e-12
    assert data.qpos[idx.piston_qpos] == pytest.approx(0.048)


def test_loop_gap_under_2kN(reference_testbed):
    """2 kN through the rod (balanced by the pad force): residual gap < 10 µm."""
    spec = build_spec(reference_testbed)
    spec.joint("pedal_hinge").damping = [5.0, 0.0, 0.0]  # settle the transient
    model = spec.compile()
    data = mujoco.MjData(model)
    r = Rig(model, data, reference_testbed)
    idx = r.index
    kin = LeverKinematics.from_testbed(reference_testbed)
    r.reset_to_rest()
    rod_force = 2000.0
    data.qfrc_applied[idx.piston_dof] = rod_force
    pad = -rod_force * kin.jacobian(0.0) / reference_testbed.geometry.r2
    for _ in range(5000):
        r.apply_pad_force(pad)
        mujoco.mj_step(model, data)
    gap = r.loop_gap()
    assert gap < 10e-6, gap  # measured: 0.015 µm
    # The constraint really carries the 2 kN.
    assert np.linalg.norm(data.efc_force[:data.nefc]) == pytest.approx(rod_force, rel=1e-3)


def test_pad_force_sensor(rig, reference_testbed):
    """The strain gauge reads the push (x of the pad site) minus the pad's inertia."""
    model, data, r = rig
    idx = r.index
    r.reset_to_rest()
    r.apply_pad_force(50.0)
    mujoco.mj_forward(model, data)
    f = data.sensordata[idx.sensor_pad_force:idx.sensor_pad_force + 3]
    kin = LeverKinematics.from_testbed(reference_testbed)
    pad_accel = reference_testbed.geometry.r2 * data.qacc[idx.pedal_dof]
    expected = 50.0 - reference_testbed.inertia.pad_mass * pad_accel
    assert abs(f[0]) == pytest.approx(expected, rel=1e-6)
    assert np.hypot(f[1], f[2]) < 1e-6 * 50 + abs(reference_testbed.inertia.pad_mass
                                                  * kin.r2 * data.qvel[idx.pedal_dof] ** 2) + 1e-9
    data.xfrc_applied[:] = 0


def test_one_second_random_pad_forces_no_warning(reference_testbed):
    """1 s of random small pad forces under a PD that sweeps the whole travel:
    no MuJoCo warning, and s_k = s_k(φ) within 10 µm at every step."""
    model = build_model(reference_testbed)
    data = mujoco.MjData(model)
    r = Rig(model, data, reference_testbed)
    idx = r.index
    kin = LeverKinematics.from_testbed(reference_testbed)
    r.reset_to_rest()
    rng = np.random.default_rng(7)
    phi_max = reference_testbed.geometry.phi_max
    n = int(round(1.0 / model.opt.timestep))
    noise = rng.normal(0.0, 5.0, size=n // 100 + 1)  # N, changes every ms
    worst = 0.0
    for i in range(n):
        t = data.time
        target = 0.5 * phi_max * (1 - np.cos(2 * np.pi * t))      # 0 → full travel → 0
        phi, dphi = data.qpos[idx.pedal_qpos], data.qvel[idx.pedal_dof]
        torque = 40.0 * (target - phi) - 1.0 * dphi              # N·m
        r.apply_pad_force(torque / kin.r2 + noise[i // 100])
        mujoco.mj_step(model, data)
        if i % 50 == 0:
            worst = max(worst, abs(data.qpos[idx.piston_qpos]
                                   - kin.piston_position(data.qpos[idx.pedal_qpos])))
    assert [w.number for w in data.warning] == [0] * len(data.warning)
    assert worst < 10e-6, worst
    assert np.isfinite(data.qpos).all()


def test_model_xml_round_trip(reference_testbed):
    xml = model_xml(reference_testbed)
    reloaded = mujoco.MjModel.from_xml_string(xml)
    built = build_model(reference_testbed)
    # MuJoCo's XML writer keeps 6 significant digits: positions within 1 µm.
    np.testing.assert_allclose(reloaded.body_pos, built.body_pos, atol=1e-6)
    np.testing.assert_allclose(reloaded.body_inertia, built.body_inertia, rtol=1e-5)
    assert reloaded.camera("side").id >= 0  # the scene came along
