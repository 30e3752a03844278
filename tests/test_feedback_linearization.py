"""The feedback-linearizing controller: inverse model, poles, observer, closed loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.loop.metrics import compute_metrics
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.presets import ideal, realistic
from bbw_mj.params.scenarios import BUILTIN, Scenario
from bbw_mj.physics import hydraulics as hy
from bbw_mj.physics.kinematics import LeverKinematics
from controllers.feedback_linearization import (
    FeedbackLinearizationConfig,
    FeedbackLinearizingController,
    observer_gains,
    valve_lag_of,
)

T = 1e-4


def test_pole_assignment_eq16():
    cfg = FeedbackLinearizationConfig(pole_1=-150.0, pole_2=-260.0, pole_3=-400.0)
    K0, K1, K2 = cfg.gains
    roots = np.sort(np.roots([1.0, K2, K1, K0]).real)
    np.testing.assert_allclose(roots, [-400.0, -260.0, -150.0], rtol=1e-9)
    K0, K1, K2 = FeedbackLinearizationConfig().gains
    w = 2 * math.pi * 40
    assert (K0, K1, K2) == pytest.approx((w ** 3, 3 * w ** 2, 3 * w), rel=1e-12)


def test_observer_poles():
    L = np.array(observer_gains(T, 600.0))
    A = np.array([[1.0, T, 0.5 * T * T], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    M = A - np.outer(L, [1.0, 0.0, 0.0]) @ A
    z = math.exp(-2 * math.pi * 600.0 * T)
    # a triple eigenvalue is ill-conditioned (error ~ eps^(1/3)): check the polynomial
    np.testing.assert_allclose(np.poly(M), np.poly([z, z, z]), atol=1e-12)


def plant_jerk(tb, kin_lever, U, phi, s, v, a, p1, p2, F, dF, eps):
    """s⃛ of the plant's own equations (2'), (3) with tanh, (6), (7), independently written."""
    c, f, val, fr = tb.cylinder, tb.fluid, tb.valve, tb.friction
    q1, q2 = hy.valve_flows(U, p1, p2, val, f)
    d1, d2 = hy.pressure_rates(s, v, p1, p2, q1, q2, c, f, fr)
    J, J1, _ = kin_lever.jacobian_derivatives(phi)
    dFk = tb.geometry.r2 * (dF / J - F * J1 * (v / J) / J ** 2)
    dFf = fr.viscous * a + fr.coulomb / eps / math.cosh(v / eps) ** 2 * a
    m, m_s, m_ss = kin_lever.effective_mass_derivatives(phi)
    return (c.A1 * d1 - c.A2 * d2 - dFf + dFk - 2 * m_s * v * a - 0.5 * m_ss * v ** 3) / m


def test_inverse_gives_the_commanded_jerk_in_both_branches(reference_testbed):
    """Controller model = plant: the plant's jerk equals v within 1e-6 relative."""
    tb = reference_testbed
    ctl = FeedbackLinearizingController(tb, T, FeedbackLinearizationConfig(hold_compensation=False))
    kin = LeverKinematics.from_testbed(tb)
    kin_lever = dataclasses.replace(
        kin, I_pedal=tb.inertia.I_pedal - tb.inertia.pad_mass * tb.geometry.r2 ** 2)
    rng = np.random.default_rng(42)
    branches = set()
    worst = 0.0
    for _ in range(400):
        phi = rng.uniform(0.0, tb.geometry.phi_max)
        s = float(kin.piston_position(phi))
        v, a = rng.uniform(-0.3, 0.3), rng.uniform(-20, 20)
        p1, p2 = rng.uniform(5e5, 95e5, size=2)
        F, dF = rng.uniform(0, 600), rng.uniform(-5000, 5000)
        jerk = rng.uniform(-3000, 3000)
        U, N, branch, _ = ctl.inverse(phi, s, v, a, p1, p2, F, dF, jerk, v, a)
        if abs(U) > 1.0:
            continue
        branches.add(branch)
        got = plant_jerk(tb, kin_lever, U, phi, s, v, a, p1, p2, F, dF, ctl.config.tanh_velocity)
        worst = max(worst, abs(got - jerk) / max(abs(jerk), 1.0))
    assert branches == {1, -1}
    assert worst < 1e-6, worst


def offset_init(tb, travel_offset):
    """Start with the pedal pushed by ``travel_offset`` m, loop closed, pressures balanced."""
    kin = LeverKinematics.from_testbed(tb)

    def init(model, data, plant):
        phi = travel_offset / tb.geometry.r2
        theta = float(np.arctan2(*(kin.rod_eye(phi) - kin.mount)[::-1])
                      - np.arctan2(*(kin.rod_eye(0.0) - kin.mount)[::-1]))
        data.qpos[model.joint("pedal_hinge").qposadr[0]] = phi
        data.qpos[model.joint("cylinder_pivot").qposadr[0]] = -theta
        data.qpos[plant.qpos_adr] = float(kin.piston_position(phi))
    return init


def test_error_dynamics_decay_with_the_requested_poles(reference_testbed):
    tb = reference_testbed.replace(**{"friction.coulomb": 0.0})
    ctl = FeedbackLinearizingController(tb, T)
    still = Scenario("still", 0.06, "ramps", (0.0, 1.0), (0.0, 0.0))
    r = simulate(tb, load_feel_profile("conventional"), still, ctl,
                 init=offset_init(tb, 0.5e-3))
    assert r["loop_gap"].max() < 1e-6  # the offset state was consistent
    t, e = r["time"], r["tracking_error"]
    assert abs(e[0]) > 1e-4
    # From rest (ė = ë = 0) the triple pole −ω gives e/e0 = (1 + ωt + (ωt)²/2)·e^(−ωt).
    sel = t < 0.05
    tt, ee = t[sel], e[sel] / e[0]

    def residual(x):
        w = x[0]
        return (1 + w * tt + 0.5 * (w * tt) ** 2) * np.exp(-w * tt) - ee

    fit = least_squares(residual, [200.0])
    assert fit.x[0] == pytest.approx(2 * math.pi * 40, rel=0.05), fit.x
    assert np.abs(fit.fun).max() < 0.02  # the triple-pole shape explains the decay


@pytest.fixture(scope="module")
def profile():
    return load_feel_profile("conventional")


@pytest.mark.parametrize("name, bound", [("fast-apply", 0.25e-3), ("slow-apply", 0.05e-3)])
def test_default_settings(reference_testbed, profile, name, bound):
    st = ideal(reference_testbed)
    r = simulate(st.plant, profile, BUILTIN[name], FeedbackLinearizingController(st.controller_model, T))
    m = compute_metrics(r, profile)
    assert m["peak_piston_error_m"] <= bound, m
    assert m["saturation_time_s"] == 0.0
    assert m["mujoco_warnings"] == 0 and m["cavitation_steps"] == 0


def test_realistic_settings_fast_apply(reference_testbed, profile):
    st = realistic(reference_testbed)
    cfg = FeedbackLinearizationConfig(valve_lag_compensation=True, valve_lag=valve_lag_of(150.0, 0.7))
    r = simulate(st.plant, profile, BUILTIN["fast-apply"],
                 FeedbackLinearizingController(st.controller_model, T, cfg), sensors=st.sensors)
    m = compute_metrics(r, profile)
    assert m["peak_piston_error_m"] <= 1.0e-3, m
    assert m["mujoco_warnings"] == 0
    # No limit cycle while the force is held and after the release: the motion left
    # is the loop's response to sensor noise — small, and broadband (no spectral
    # line: the strongest 4 Hz bin holds a small share of the velocity variance;
    # measured 10 % and 11 %, a limit cycle would hold most of it).
    t, v = r["time"], r["piston_velocity"]
    for lo, hi in ((0.35, 0.6), (2.45, 2.7)):
        sel = (t > lo) & (t < hi)
        assert np.ptp(r["tracking_error"][sel]) < 0.1e-3, (lo, hi)
        power = np.abs(np.fft.rfft(v[sel] - v[sel].mean())) ** 2
        assert power.max() / power.sum() < 0.25, (lo, hi)


def test_without_valve_compensation_realistic_is_poor(reference_testbed, profile):
    """The paper's law alone (instantaneous-valve assumption) misses by millimetres:
    the compensation is what makes the realistic bound."""
    st = realistic(reference_testbed)
    r = simulate(st.plant, profile, BUILTIN["fast-apply"],
                 FeedbackLinearizingController(st.controller_model, T), sensors=st.sensors,
                 duration=0.2)
    assert compute_metrics(r)["peak_piston_error_m"] > 1.0e-3


def test_halving_the_physics_step(reference_testbed, profile):
    """The default step is converged for the closed loop (fast push, first 0.3 s): halving it
    moves the peak tracking error < 5 %, the piston < 1 µm and the pressures < 0.1 bar."""
    from bbw_mj.rig.spec import build_model
    dt0 = build_model(reference_testbed).opt.timestep
    runs = [simulate(reference_testbed, profile, BUILTIN["fast-apply"],
                     FeedbackLinearizingController(reference_testbed, T), duration=0.3,
                     physics_step=dt) for dt in (dt0, dt0 / 2)]
    peaks = [np.abs(r["tracking_error"]).max() for r in runs]
    assert peaks[1] == pytest.approx(peaks[0], rel=0.05), peaks
    a, b = runs
    assert np.abs(a["piston_position"] - b["piston_position"]).max() < 1e-6
    assert max(np.abs(a["p1"] - b["p1"]).max(), np.abs(a["p2"] - b["p2"]).max()) < 0.1e5


def test_closed_loop_matches_an_independent_ode_solution(reference_testbed, profile):
    """Without dry friction (which solve_ivp cannot stick), the MuJoCo loop at the default
    step follows the one-DOF solve_ivp loop of benchmarks/scipy_baseline.py (same
    equations, controller and reference, rtol 1e-10) within 2 µm on the piston."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from scipy_baseline import run_scipy
    tb = reference_testbed.replace(**{"friction.coulomb": 0.0})
    r = simulate(tb, profile, BUILTIN["fast-apply"], FeedbackLinearizingController(tb, T),
                 duration=0.1)
    _, s_ref, _, _ = run_scipy(0.1, rtol=1e-10, atol_scale=1e-12, period=T, testbed=tb)
    assert r["piston_position"][-1] < r["piston_position"][0] - 2e-3     # it moved 3 mm
    assert np.abs(r["piston_position"] - s_ref).max() < 2e-6
