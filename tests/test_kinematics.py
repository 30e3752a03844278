"""Analytic kinematics against finite differences and against MuJoCo's own."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from rig_helpers import close_loop, random_geometries

from bbw_mj.physics.kinematics import LeverKinematics
from bbw_mj.rig.accessor import Rig
from bbw_mj.rig.spec import build_model


def test_reference_figures(reference_testbed):
    kin = LeverKinematics.from_testbed(reference_testbed)
    # reference-testbed.md: pedal ratio about 4.1 at rest, 5.1 at 102 mm of travel.
    assert kin.pedal_ratio(0.0) == pytest.approx(4.14, abs=0.01)
    assert kin.pedal_ratio(0.102 / 0.28) == pytest.approx(5.12, abs=0.01)
    assert kin.piston_position(0.0) == pytest.approx(0.048, abs=1e-15)
    assert kin.jacobian(0.0) < 0


def test_derivatives_against_finite_differences(reference_testbed):
    kin = LeverKinematics.from_testbed(reference_testbed)
    phi = np.linspace(0, reference_testbed.geometry.phi_max, 41)
    h = 1e-6
    J, J1, J2 = kin.jacobian_derivatives(phi)
    fd = lambda f: (f(phi + h) - f(phi - h)) / (2 * h)
    np.testing.assert_allclose(J, fd(kin.piston_position), rtol=1e-8)
    np.testing.assert_allclose(J1, fd(kin.jacobian), rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(J2, fd(lambda p: kin.jacobian_derivatives(p)[1]), rtol=1e-5, atol=1e-9)


def test_piston_derivatives_chain_rule(reference_testbed):
    """s_k(φ(t)) differentiated numerically in time equals the analytic chain rule."""
    kin = LeverKinematics.from_testbed(reference_testbed)
    t = np.linspace(0.0, 0.5, 5001)
    w = 7.0
    phi = 0.2 + 0.15 * np.sin(w * t)
    s = kin.piston_position(phi)
    s_an, v, a, j = kin.piston_derivatives(phi, 0.15 * w * np.cos(w * t),
                                           -0.15 * w ** 2 * np.sin(w * t),
                                           -0.15 * w ** 3 * np.cos(w * t))
    dt = t[1] - t[0]
    np.testing.assert_allclose(s_an, s, rtol=0, atol=1e-15)
    sl = slice(10, -10)
    np.testing.assert_allclose(np.gradient(s, dt)[sl], v[sl], rtol=0, atol=1e-6 * np.abs(v).max())
    np.testing.assert_allclose(np.gradient(v, dt)[sl], a[sl], rtol=0, atol=1e-5 * np.abs(a).max())
    np.testing.assert_allclose(np.gradient(a, dt)[sl], j[sl], rtol=0, atol=1e-5 * np.abs(j).max())


def test_inverse(reference_testbed):
    kin = LeverKinematics.from_testbed(reference_testbed)
    phi = np.linspace(0, reference_testbed.geometry.phi_max, 17)
    np.testing.assert_allclose(kin.angle_from_piston(kin.piston_position(phi)), phi, atol=1e-12)


def test_effective_mass_derivatives(reference_testbed):
    kin = LeverKinematics.from_testbed(reference_testbed)
    phi = np.linspace(0.01, reference_testbed.geometry.phi_max - 0.01, 9)
    m, m_s, m_ss = kin.effective_mass_derivatives(phi)
    # Check against differences in the piston coordinate via the inverse map.
    s = kin.piston_position(phi)
    h = 1e-5
    m_of_s = lambda sk: kin.effective_mass(kin.angle_from_piston(sk, phi))
    np.testing.assert_allclose(m_s, (m_of_s(s + h) - m_of_s(s - h)) / (2 * h), rtol=1e-5)
    np.testing.assert_allclose(m_ss, (m_of_s(s + h) - 2 * m + m_of_s(s - h)) / h ** 2, rtol=2e-3)
    # The paper's m(φ) differs from the exact one only by the cylinder swing term.
    assert np.all(kin.effective_mass(phi) >= kin.effective_mass_paper(phi))
    # Measured: 0.36 % at rest, 2.4 % at 112 mm, 3.3 % at the full 150 mm.
    assert np.all(kin.effective_mass(phi) / kin.effective_mass_paper(phi) - 1 < 0.035)


def check_against_mujoco(testbed, n_phi=12):
    """Max |s_k| error (m), max relative J error and max relative m error.

    Seal friction is switched off so that the test force accelerates the linkage.
    """
    testbed = testbed.replace(**{"friction.viscous": 0.0, "friction.coulomb": 0.0})
    model = build_model(testbed)
    data = mujoco.MjData(model)
    rig = Rig(model, data, testbed)
    idx = rig.index
    kin = LeverKinematics.from_testbed(testbed)
    rig.reset_to_rest()
    phis = np.linspace(0.0, testbed.geometry.phi_max, n_phi)
    err_s = err_J = err_m = 0.0
    guess = (0.0, None)
    h = 1e-5
    for phi in phis:
        theta, s = close_loop(model, data, idx, phi, guess)
        guess = (theta, s)
        err_s = max(err_s, abs(s - kin.piston_position(phi)))
        _, sp = close_loop(model, data, idx, phi + h, guess)
        _, sm = close_loop(model, data, idx, phi - h, guess)
        J_fd = (sp - sm) / (2 * h)
        err_J = max(err_J, abs(kin.jacobian(phi) / J_fd - 1))
        # Effective mass: a known force on the piston from rest; MuJoCo's
        # acceleration fitted over 2 ms (the soft loop closure's impedance
        # shows in a single step's qacc, see docs/model.md).
        close_loop(model, data, idx, phi, guess)
        data.qvel[:] = 0.0
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[idx.piston_dof] = 10.0
        mujoco.mj_forward(model, data)
        t, x = [], []
        t0 = data.time
        for _ in range(int(round(2e-3 / model.opt.timestep))):
            mujoco.mj_step(model, data)
            t.append(data.time)
            x.append(data.qpos[idx.piston_qpos] - s)
        accel = 2.0 * np.polyfit(np.array(t) - t0, np.array(x), 3)[1]
        err_m = max(err_m, abs(10.0 / accel / kin.effective_mass(phi) - 1))
    return err_s, err_J, err_m


def test_mujoco_matches_analytic_reference(reference_testbed):
    err_s, err_J, err_m = check_against_mujoco(reference_testbed)
    assert err_s < 10e-6, err_s
    assert err_J < 0.005, err_J
    assert err_m < 0.01, err_m


def test_mujoco_matches_analytic_random_geometries():
    worst = np.zeros(3)
    for tb in random_geometries(50, seed=20261212):
        worst = np.maximum(worst, check_against_mujoco(tb, n_phi=4))
    assert worst[0] < 10e-6, worst
    assert worst[1] < 0.005, worst
    assert worst[2] < 0.01, worst


def test_scalar_fast_path_equals_the_vector_form(reference_testbed):
    """A float φ takes the math-module path (the loop's); it agrees with numpy's to roundoff."""
    kin = LeverKinematics.from_testbed(reference_testbed)
    phi = np.linspace(0, reference_testbed.geometry.phi_max, 101)
    for name in ("piston_position", "jacobian_derivatives", "effective_mass",
                 "cylinder_swing_rate"):
        f = getattr(kin, name)
        scalar = np.array([f(float(x)) for x in phi]).T
        np.testing.assert_allclose(scalar, np.array(f(phi)), rtol=1e-14, atol=0, err_msg=name)
    s = np.array([kin.piston_derivatives(float(x), 0.3, 2.0, -5.0) for x in phi]).T
    np.testing.assert_allclose(s, np.array(kin.piston_derivatives(phi, 0.3, 2.0, -5.0)),
                               rtol=1e-14)


# ------------------------------------------------------------------ compiled path


def test_hypot_is_cpythons_math_hypot_bit_for_bit():
    """linkage.hypot (plain and compiled) rounds as math.hypot does (not as the C library's)."""
    import math

    from bbw_mj import linkage
    rng = np.random.default_rng(17)
    n = 20000
    a = np.concatenate([rng.uniform(-0.3, 0.3, n), rng.normal(size=n) * 10.0 ** rng.uniform(-300, 300, n),
                        [0.0, -0.0, 5e-324, 1e-310, 1.7976931348623157e308, math.inf, 3.0]])
    b = np.concatenate([rng.uniform(-0.3, 0.3, n), rng.normal(size=n) * 10.0 ** rng.uniform(-300, 300, n),
                        [0.0, 1e-310, 5e-324, 1e-310, 1.7976931348623157e308, 1.0, 4.0]])
    want = [math.hypot(x, y) for x, y in zip(a.tolist(), b.tolist())]
    assert [linkage.hypot(x, y) for x, y in zip(a.tolist(), b.tolist())] == want
    assert [linkage.SCALAR.hypot(x, y) for x, y in zip(a.tolist(), b.tolist())] == want
    assert math.isnan(linkage.SCALAR.hypot(math.nan, 1.0))
    assert linkage.SCALAR.hypot(math.nan, math.inf) == math.inf


def test_compiled_terms_equal_the_math_module_form():
    """terms_scalar (terms with m = SCALAR, compiled) = terms(…, math), bit for bit."""
    import math

    from bbw_mj import linkage
    for tb in random_geometries(20, seed=5):
        g = tb.geometry
        cx, cz = linkage.mount(g.r1, g.alpha, g.l_c0)
        for phi in np.linspace(-0.05, g.phi_max + 0.05, 97).tolist():
            want = linkage.terms(phi, g.r1, cx, cz, math)
            assert linkage.terms_scalar(phi, g.r1, cx, cz) == want
            assert linkage.third_derivative_scalar(*want[:3]) == linkage.third_derivative(*want[:3])


def test_compiled_kinematics_equal_the_methods(reference_testbed):
    """kin_*(params, …) = the LeverKinematics methods' float path, bit for bit."""
    from bbw_mj.physics import kinematics as K
    rng = np.random.default_rng(3)
    for tb in [reference_testbed, *random_geometries(6, seed=11)]:
        kin = LeverKinematics.from_testbed(tb)
        p = kin.params_array
        assert not p.flags.writeable and p[K.KIN_TWO] == 2.0 and p[K.KIN_THREE] == 3.0
        for phi in rng.uniform(0.0, tb.geometry.phi_max, 60).tolist():
            rates = (rng.normal(), rng.normal() * 30.0, rng.normal() * 1e3)
            assert K.kin_terms(p, phi) == kin._terms_math(phi)
            assert K.kin_piston_position(p, phi) == kin.piston_position(phi)
            assert K.kin_jacobian(p, phi) == kin.jacobian(phi)
            assert K.kin_jacobian_derivatives(p, phi) == kin.jacobian_derivatives(phi)
            assert K.kin_piston_derivatives(p, phi, *rates) == kin.piston_derivatives(phi, *rates)
            assert K.kin_effective_mass(p, phi) == kin.effective_mass(phi)
            assert K.kin_effective_mass_paper(p, phi) == kin.effective_mass_paper(phi)
            h = 1e-5                                 # the method's Python form, by hand
            mp, mm = (kin._mass_of_terms(kin._terms_math(phi + h)),
                      kin._mass_of_terms(kin._terms_math(phi - h)))
            J, J1, _ = kin.jacobian_derivatives(phi)
            want = K.mass_slopes(kin.effective_mass(phi), mp, mm, J, J1, h)
            assert K.kin_effective_mass_derivatives(p, phi, h) == want
            assert kin.effective_mass_derivatives(phi) == want


def test_piston_motion_is_the_chain_rule_by_hand(reference_testbed):
    """The shared equation with CPython's powers: s̈ = J·φ̈ + J'·φ̇², s⃛ = J·φ⃛ + 3J'φ̇φ̈ + J''φ̇³."""
    from bbw_mj.physics.kinematics import piston_motion
    kin = LeverKinematics.from_testbed(reference_testbed)
    phi, pd, pdd, pddd = 0.21, -0.7, 13.0, -450.0
    J, J1, J2 = kin.jacobian_derivatives(phi)
    d = kin.eye_to_eye(phi)
    want = (d - kin.closed_length, J * pd, J * pdd + J1 * pd ** 2,
            J * pddd + 3.0 * J1 * pd * pdd + J2 * pd ** 3)
    assert piston_motion(d, J, J1, J2, kin.closed_length, pd, pdd, pddd) == want
    assert kin.piston_derivatives(phi, pd, pdd, pddd) == want
