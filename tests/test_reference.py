"""The trajectory generation module: feel → filtered derivatives → piston coordinates."""

from __future__ import annotations

import numpy as np
import pytest

from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.feel.reference import ReferenceGenerator
from bbw_mj.params.scenarios import BUILTIN
from bbw_mj.physics.kinematics import LeverKinematics


def run(dt, scenario="fast-apply"):
    from bbw_mj.params.testbed import load_testbed
    kin = LeverKinematics.from_testbed(load_testbed())
    gen = ReferenceGenerator(load_feel_profile("conventional"), kin, dt)
    sc = BUILTIN[scenario]
    t = np.arange(0.0, 0.6, dt)
    refs = [gen.step(sc.force_at(x)) for x in t]
    return t, kin, refs


def test_piston_reference_is_the_kinematic_image():
    t, kin, refs = run(1e-4)
    travel = np.array([r.travel_f for r in refs])
    piston = np.array([r.piston for r in refs])
    phi = travel / kin.r2
    expect = np.array(kin.piston_derivatives(phi[:, 0], phi[:, 1], phi[:, 2], phi[:, 3])).T
    np.testing.assert_allclose(piston, expect, rtol=1e-12, atol=1e-15)


def test_derivatives_are_consistent_in_time():
    """Each output is the time derivative of the one before (finite differences)."""
    t, kin, refs = run(1e-4)
    p = np.array([r.piston for r in refs])
    dt = t[1] - t[0]
    for i in range(3):
        fd = np.gradient(p[:, i], dt)[5:-5]
        scale = np.abs(p[:, i + 1]).max()
        assert np.abs(fd - p[5:-5, i + 1]).max() < 0.02 * scale, i


def test_halving_the_control_period():
    """The reference at 5 kHz and 10 kHz agrees at common instants (FOH + exact ZOH-free filter)."""
    t1, _, r1 = run(2e-4)
    t2, _, r2 = run(1e-4)
    a = np.array([r.piston for r in r1])
    b = np.array([r.piston for r in r2])[::2][:len(a)]
    # position within 40 µm, jerk within 3 % of its peak (the feel solver is first order in dt)
    assert np.abs(a[:, 0] - b[:, 0]).max() < 40e-6
    assert np.abs(a[:, 3] - b[:, 3]).max() < 0.03 * np.abs(b[:, 3]).max()


def test_filter_order_needs_jerk():
    from bbw_mj.params.testbed import load_testbed
    with pytest.raises(ValueError, match="jerk"):
        ReferenceGenerator(load_feel_profile("conventional"),
                           LeverKinematics.from_testbed(load_testbed()), 1e-4, filter_order=3)


def test_compiled_sample_equals_the_python_blocks():
    """reference_step (one compiled call) = feel.step → svf.step → piston_derivatives, bit for bit."""
    from bbw_mj.params.testbed import load_testbed
    kin = LeverKinematics.from_testbed(load_testbed())
    rng = np.random.default_rng(2)
    for feel in ("conventional", "soft-long"):
        for order in (4, 6):
            a = ReferenceGenerator(load_feel_profile(feel), kin, 1e-4, filter_order=order)
            b = ReferenceGenerator(load_feel_profile(feel), kin, 1e-4, filter_order=order)
            b._compiled = False                      # the blocks called one by one from Python
            sc = BUILTIN["fast-apply"]
            for x in np.arange(0.0, 0.5, 1e-4).tolist():
                f = sc.force_at(x) + 10.0 * rng.normal()
                ra, rb = a.step(f), b.step(f)
                assert ra == rb
            assert np.array_equal(a.svf.state, b.svf.state) and not a.svf.state.flags.writeable
            assert a.feel.travel_m == b.feel.travel_m and a.feel.phase == b.feel.phase
            assert all(type(v) is float for v in (ra.travel, *ra.travel_f, *ra.piston))
    with pytest.raises(ValueError):
        a.step(float("nan"))
