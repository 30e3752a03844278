"""The hydraulic plant inside MuJoCo: analytic steady states, hydraulic frequency,
volume balance, robustness, callback hygiene and the beyond-the-paper options."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.optimize import brentq

from bbw_mj.errors import BbwError
from bbw_mj.loop.open_loop import run_open_loop
from bbw_mj.physics import hydraulics as hy
from bbw_mj.physics.kinematics import LeverKinematics
from bbw_mj.rig.plant import HydraulicCylinder, PlantConfigError
from bbw_mj.rig.spec import build_bench_spec, build_model, build_spec

LOAD_MASS = 5.0  # kg on the bench, on top of m_piston


def frictionless(tb):
    return tb.replace(**{"friction.coulomb": 0.0})


def bench_steady_state(tb, u, load_damping):
    """Analytic steady extension: A1·v = k·u·g(p_S − p1), A2·v = k·u·g(p2 − p0),
    p1·A1 − p2·A2 = (a_f + c)·v + b_f."""
    c, f, v = tb.cylinder, tb.fluid, tb.valve
    k, pc = v.flow_coefficient, v.p_transition

    def p_from_flow(q, sign_supply):
        # invert g(Δp) = q/(k·u) for Δp (g is monotone)
        target = q / (k * u)
        return brentq(lambda dp: hy.orifice(dp, pc) - target, 0.0, 2 * f.p_supply)

    def balance(vel):
        p1 = f.p_supply - p_from_flow(c.A1 * vel, 1)
        p2 = f.p_tank + p_from_flow(c.A2 * vel, -1)
        return p1 * c.A1 - p2 * c.A2 - (tb.friction.viscous + load_damping) * vel - tb.friction.coulomb

    vmax = k * u * math.sqrt(f.p_supply) / c.A1
    vel = brentq(balance, 1e-9, vmax)
    return vel, f.p_supply - p_from_flow(c.A1 * vel, 1), f.p_tank + p_from_flow(c.A2 * vel, -1)


def test_bench_constant_command_matches_analytic(reference_testbed):
    tb = reference_testbed
    u, c_load = 0.15, 2.0e4
    r = run_open_loop(tb, 0.03, lambda t: u, bench=True, record_every=40,
                      bench_kwargs={"load_mass": LOAD_MASS, "load_damping": c_load, "s_k0": 0.01})
    vel, p1, p2 = bench_steady_state(tb, u, c_load)
    tail = r.time > 0.02
    assert r.warnings == 0
    assert np.mean(r.v_k[tail]) == pytest.approx(vel, rel=0.005)
    assert np.mean(r.p1[tail]) == pytest.approx(p1, rel=0.005)
    assert np.mean(r.p2[tail]) == pytest.approx(p2, rel=0.005)
    # Retracting with U < 0: the corrected eq. (7) signs drive the piston in.
    r = run_open_loop(tb, 0.01, lambda t: -u, bench=True, record_every=40,
                      bench_kwargs={"load_mass": LOAD_MASS, "load_damping": c_load, "s_k0": 0.04})
    assert r.v_k[-1] < 0 and r.s_k[-1] < 0.04


def oscillation_frequency(t, v):
    """Mean angular frequency from the zero crossings of a velocity signal, rad/s."""
    s = np.sign(v)
    idx = np.nonzero(s[1:] * s[:-1] < 0)[0]
    # linear interpolation of the crossing instants
    tc = t[idx] - v[idx] * (t[idx + 1] - t[idx]) / (v[idx + 1] - v[idx])
    half_periods = np.diff(tc)
    return math.pi / np.mean(half_periods[1:-1])


def test_hydraulic_frequency_bench(reference_testbed):
    tb = frictionless(reference_testbed)
    s0 = tb.geometry.s_k0

    def kick(model, data, plant):
        data.qvel[plant.dof_adr] = 1e-3

    r = run_open_loop(tb, 0.05, lambda t: 0.0, bench=True, init=kick,
                      bench_kwargs={"load_mass": LOAD_MASS, "s_k0": s0})
    p1, p2 = hy.rest_pressures(tb.cylinder, tb.fluid)
    m = tb.inertia.m_piston + LOAD_MASS
    w_h = hy.hydraulic_frequency(s0, p1, p2, m, tb.cylinder, tb.fluid)
    zeta = tb.friction.viscous / (2 * m * w_h)
    w = oscillation_frequency(r.time, r.v_k)
    assert w == pytest.approx(w_h * math.sqrt(1 - zeta ** 2), rel=0.02)


def test_hydraulic_frequency_rig(reference_testbed):
    tb = frictionless(reference_testbed)
    kin = LeverKinematics.from_testbed(tb)
    s0 = tb.geometry.s_k0

    def kick(model, data, plant):
        data.qvel[plant.dof_adr] = 1e-3
        data.qvel[model.joint("pedal_hinge").dofadr[0]] = 1e-3 / kin.jacobian(0.0)
        data.qvel[model.joint("cylinder_pivot").dofadr[0]] = 1e-3 * kin.cylinder_swing_rate(0.0) / kin.jacobian(0.0)

    r = run_open_loop(tb, 0.05, lambda t: 0.0, lambda t: 0.0, init=kick)
    assert r.warnings == 0
    p1, p2 = hy.rest_pressures(tb.cylinder, tb.fluid)
    m = kin.effective_mass(0.0)
    w_h = hy.hydraulic_frequency(s0, p1, p2, m, tb.cylinder, tb.fluid)
    zeta = tb.friction.viscous / (2 * m * w_h)
    w = oscillation_frequency(r.time, r.v_k)
    assert w == pytest.approx(w_h * math.sqrt(1 - zeta ** 2), rel=0.02)


def test_volume_balance(reference_testbed):
    """∫Q1 dt = A1·Δs_k + ∫V1/E dp1 (and likewise chamber 2) within 0.1 %."""
    tb = reference_testbed
    valve = lambda t: 0.3 if t < 0.01 else (-0.2 if t < 0.03 else 0.1 * math.sin(400 * t))
    r = run_open_loop(tb, 0.06, valve, lambda t: 120.0)
    assert r.cavitation_steps == 0
    c, f = tb.cylinder, tb.fluid
    v1, v2 = hy.chamber_volumes(r.s_k, c)
    trap = lambda y, x: float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))
    for q, vol, p, area, sign in ((r.q1, v1, r.p1, c.A1, 1), (r.q2, v2, r.p2, c.A2, -1)):
        inflow = trap(q[1:], r.time[1:])  # flows are those of each step (q[0] is pre-run)
        swept = sign * area * (r.s_k[-1] - r.s_k[1])
        compressed = trap(vol[1:] / f.bulk_modulus, p[1:])
        scale = trap(np.abs(q[1:]), r.time[1:])
        assert abs(inflow - swept - compressed) < 1e-3 * scale, (inflow, swept, compressed)


@pytest.mark.parametrize("supply", [0.0, 100e5])
@pytest.mark.parametrize("start", ["retracted", "extended"])
@pytest.mark.parametrize("u", [-1.0, 1.0])
def test_valve_slams_stay_physical(reference_testbed, supply, start, u):
    tb = reference_testbed.replace(**{"fluid.p_supply": supply})
    s0 = 1e-4 if start == "retracted" else tb.cylinder.stroke - 1e-4
    r = run_open_loop(tb, 0.03, lambda t: u, bench=True, record_every=4,
                      bench_kwargs={"load_mass": LOAD_MASS, "s_k0": s0})
    for x in (r.s_k, r.v_k, r.p1, r.p2):
        assert np.isfinite(x).all()
    assert r.warnings == 0
    p_hi = max(supply, hy.rest_pressures(tb.cylinder, tb.fluid)[1]) * 1.05 + 1e5
    assert r.p1.min() >= tb.fluid.p_vapour and r.p2.min() >= tb.fluid.p_vapour
    assert r.p1.max() <= p_hi and r.p2.max() <= p_hi
    assert -1e-4 <= r.s_k.min() and r.s_k.max() <= tb.cylinder.stroke + 1e-4


def test_valve_slams_on_the_rig(reference_testbed):
    for u in (-1.0, 1.0):
        r = run_open_loop(reference_testbed, 0.2, lambda t, u=u: u, lambda t: 50.0, record_every=8)
        assert r.warnings == 0 and np.isfinite(r.p1).all() and np.isfinite(r.p2).all()
        assert r.p1.min() >= reference_testbed.fluid.p_vapour
        assert r.loop_gap.max() < 10e-6


def test_step_halving_open_loop(reference_testbed):
    """Open-loop default step vs half of it: piston within 1 µm, pressures within 0.1 bar."""
    from bbw_mj.loop.open_loop import OPEN_LOOP_STEP
    tb = reference_testbed
    dt = OPEN_LOOP_STEP
    valve = lambda t: 0.2 if t < 0.02 else 0.0
    a = run_open_loop(tb, 0.1, valve, lambda t: 100.0, timestep=dt, record_every=40)
    b = run_open_loop(tb, 0.1, valve, lambda t: 100.0, timestep=dt / 2, record_every=80)
    np.testing.assert_allclose(a.time, b.time, atol=1e-12)
    assert np.abs(a.s_k - b.s_k).max() < 1e-6
    assert max(np.abs(a.p1 - b.p1).max(), np.abs(a.p2 - b.p2).max()) < 0.1e5


def test_oil_column_converges_at_second_order(reference_testbed):
    """Staggered coupling + trapezoidal pressures: on the frictionless bench with the valve
    closed (no velocity-dependent forces but the seal's), halving the step divides the
    change by about four (the first-order splitting it replaced halved it)."""
    tb = frictionless(reference_testbed)

    def kick(model, data, plant):
        data.qvel[plant.dof_adr] = 1e-3

    kw = {"load_mass": LOAD_MASS, "s_k0": tb.geometry.s_k0}
    runs = {dt: run_open_loop(tb, 0.02, lambda t: 0.0, bench=True, init=kick, timestep=dt,
                              record_every=int(round(1e-4 / dt)), bench_kwargs=kw)
            for dt in (2e-5, 1e-5, 5e-6)}
    d1 = np.abs(runs[2e-5].p1 - runs[1e-5].p1).max()
    d2 = np.abs(runs[1e-5].p1 - runs[5e-6].p1).max()
    assert d1 / d2 > 3.5, (d1, d2)


def test_no_callback_and_two_models(reference_testbed):
    """The hydraulics install no MuJoCo callback: a foreign one stays in place and is
    never called, and two models stepped interleaved give each one's run alone."""
    from bbw_mj.rig import stepping
    tb = reference_testbed
    calls = []

    def sentinel_dyn(m, d, i):
        calls.append(i)
        return 0.0

    rig = build_model(tb)
    bench = build_bench_spec(tb).compile()
    solo = run_open_loop(tb, 200 * rig.opt.timestep, lambda t: 0.5, lambda t: 0.0,
                         timestep=rig.opt.timestep)
    mujoco.set_mjcb_act_dyn(sentinel_dyn)
    try:
        a, b = HydraulicCylinder(rig, tb), HydraulicCylinder(bench, tb)
        da, db = mujoco.MjData(rig), mujoco.MjData(bench)
        for m, d in ((rig, da), (bench, db)):
            mujoco.mj_resetDataKeyframe(m, d, 0)
        pa = stepping.physics_of(rig, da, a) if a.native else None
        pb = stepping.physics_of(bench, db, b) if b.native else None
        stepping.run_forward(pa, a, da)
        stepping.run_forward(pb, b, db)
        for _ in range(200):
            da.ctrl[a.actuator_id] = db.ctrl[b.actuator_id] = 0.5
            stepping.run_steps(pa, a, da, 1)
            stepping.run_steps(pb, b, db, 1)
        assert mujoco.get_mjcb_act_dyn() is sentinel_dyn and calls == []
        # Each model alone gives the same result as both interleaved.
        assert da.act[a.act_adr] == solo.p1[-1]
        assert db.act[b.act_adr] != pytest.approx(da.act[a.act_adr], rel=1e-6)  # they differ
    finally:
        mujoco.set_mjcb_act_dyn(None)


def test_force_actuator_carries_the_piston_force(reference_testbed):
    """After a step the piston-force actuator holds p1·A1 − p2·A2 of the step's start
    (eq. 2), the cylinder_force sensor reads it, the other actuators add nothing, and
    act_dot holds the rates of the step."""
    from bbw_mj.rig.accessor import Rig
    model = build_model(reference_testbed)
    data = mujoco.MjData(model)
    rig = Rig(model, data, reference_testbed)
    rig.reset_to_rest()
    plant = rig.plant
    data.ctrl[plant.actuator_id] = 0.4
    for _ in range(5):
        p1, p2 = plant.pressures(data)
        act = data.act.copy()
        rig.step_period(1)
        # act_dot reads as MuJoCo's own: the Euler update from it is the new state.
        assert np.array_equal(data.act, act + data.act_dot * model.opt.timestep)
        assert data.act_dot[plant.act_adr] != 0.0
        force = p1 * plant.A1 - p2 * plant.A2
        assert plant.force == force == data.ctrl[plant.force_ctrl]
        assert data.actuator_force[plant.force_ctrl] == force
        assert data.sensor("cylinder_force").data[0] == force
        assert data.qfrc_actuator[plant.dof_adr] == force
    assert not np.any(np.delete(data.actuator_force, plant.force_ctrl))


def test_rk4_refused(reference_testbed):
    spec = build_spec(reference_testbed)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    with pytest.raises(PlantConfigError, match="RK4"):
        HydraulicCylinder(spec.compile(), reference_testbed)
    assert issubclass(PlantConfigError, BbwError)


def test_spool_mismatch_refused(reference_testbed):
    spool = reference_testbed.replace(**{"valve.spool_dynamics": True})
    with pytest.raises(PlantConfigError, match="spool_position"):
        HydraulicCylinder(build_model(reference_testbed), spool)
    with pytest.raises(PlantConfigError, match="spool"):
        HydraulicCylinder(build_model(spool), reference_testbed)


def test_actuators_checked(reference_testbed):
    """A model whose chamber actuator has a gain (it would push the piston with p1) or
    whose valve actuator is unlimited is refused, naming the actuator."""
    spec = build_spec(reference_testbed)
    spec.actuator("chamber_1").gainprm = [1.0] + [0.0] * 9
    with pytest.raises(PlantConfigError, match="chamber_1.*fixed gain 0"):
        HydraulicCylinder(spec.compile(), reference_testbed)
    spec = build_spec(reference_testbed)
    spec.actuator("cylinder").ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    with pytest.raises(PlantConfigError, match="'cylinder'.*ctrllimited"):
        HydraulicCylinder(spec.compile(), reference_testbed)


# -- options beyond the paper --------------------------------------------------

def test_spool_dynamics_lag(reference_testbed):
    """The opening follows the exact 2nd-order step response; the piston lags."""
    tb = reference_testbed.replace(**{"valve.spool_dynamics": True})
    kw = {"load_mass": LOAD_MASS, "load_damping": 2e4, "s_k0": 0.01}
    r = run_open_loop(tb, 0.02, lambda t: 0.5, bench=True, bench_kwargs=kw)
    ideal = run_open_loop(reference_testbed, 0.02, lambda t: 0.5, bench=True, bench_kwargs=kw)
    w = 2 * math.pi * tb.valve.spool_frequency
    z = tb.valve.spool_damping
    wd = w * math.sqrt(1 - z * z)
    t = r.time
    step = 1 - np.exp(-z * w * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t))
    np.testing.assert_allclose(r.valve[1:], 0.5 * step[1:], atol=1e-9)
    # Position lags the ideal valve by about the spool's delay 2ζ/ω (first-order estimate).
    lag = 2 * z / w
    late = t > 0.01
    shift = np.mean((ideal.s_k[late] - r.s_k[late]) / ideal.v_k[late])
    assert shift == pytest.approx(lag, rel=0.15)


def test_internal_leakage_equalizes_pressures(reference_testbed):
    """Valve closed, piston blocked at an end stop: Δp decays with the analytic rate."""
    leak = 2e-12
    tb = frictionless(reference_testbed).replace(**{"friction.leakage": leak})
    c, f = tb.cylinder, tb.fluid
    s0 = c.stroke - 1e-9
    r = run_open_loop(tb, 0.02, lambda t: 0.0, bench=True, record_every=40,
                      bench_kwargs={"load_mass": LOAD_MASS, "s_k0": s0})
    # Leakage 2 → 1 raises p1 and the net force pushes the piston onto the
    # extended stop: it stays there (within the stop's µm compliance).
    assert np.abs(r.s_k - c.stroke).max() < 2e-6
    v1, v2 = hy.chamber_volumes(c.stroke, c)
    rate = leak * f.bulk_modulus * (1 / v1 + 1 / v2)
    dp = r.p1 - r.p2
    fit = np.polyfit(r.time, np.log(np.abs(dp)), 1)[0]
    assert -fit == pytest.approx(rate, rel=0.02)
    # And with leakage the steady extension is slower (flow lost across the piston).
    kw = {"load_mass": LOAD_MASS, "load_damping": 2e4, "s_k0": 0.01}
    tight = run_open_loop(reference_testbed, 0.02, lambda t: 0.15, bench=True, bench_kwargs=kw)
    leaky = run_open_loop(reference_testbed.replace(**{"friction.leakage": leak}), 0.02,
                          lambda t: 0.15, bench=True, bench_kwargs=kw)
    assert leaky.v_k[-1] < tight.v_k[-1]


def test_underlap_null_pressures(reference_testbed):
    """Centred underlapped valve, blocked piston: each chamber settles where the
    supply and tank land flows balance, p = (p_S + p0)/2 for equal lands."""
    tb = frictionless(reference_testbed).replace(**{"valve.underlap": 0.1})
    stop = {"load_mass": LOAD_MASS, "s_k0": tb.cylinder.stroke - 1e-9}  # held on the stop
    r = run_open_loop(tb, 0.06, lambda t: 0.0, bench=True, record_every=40, bench_kwargs=stop)
    assert np.abs(r.s_k - tb.cylinder.stroke).max() < 2e-6
    mid = 0.5 * (tb.fluid.p_supply + tb.fluid.p_tank)
    assert r.p1[-1] == pytest.approx(mid, rel=1e-3)
    assert r.p2[-1] == pytest.approx(mid, rel=1e-3)
    # The critical-centre valve keeps the rest pressures instead.
    r0 = run_open_loop(frictionless(reference_testbed), 0.02, lambda t: 0.0, bench=True,
                       record_every=40, bench_kwargs={"load_mass": LOAD_MASS, "s_k0": 0.03})
    assert r0.p1[-1] == pytest.approx(hy.rest_pressures(tb.cylinder, tb.fluid)[0], rel=1e-6)


def test_entrained_air_softens_the_oil_column(reference_testbed):
    """With air, the hydraulic frequency at low pressure falls as E_eff(p) predicts."""
    air = 0.005
    base = frictionless(reference_testbed).replace(**{"fluid.p_supply": 10e5})
    tb = base.replace(**{"fluid.air_fraction": air})

    def kick(model, data, plant):
        data.qvel[plant.dof_adr] = 1e-4

    kw = {"load_mass": LOAD_MASS, "s_k0": 0.03}
    r = run_open_loop(tb, 0.1, lambda t: 0.0, bench=True, init=kick, bench_kwargs=kw)
    r0 = run_open_loop(base, 0.1, lambda t: 0.0, bench=True, init=kick, bench_kwargs=kw)
    p1, p2 = hy.rest_pressures(tb.cylinder, tb.fluid)
    m = tb.inertia.m_piston + LOAD_MASS
    w_air = hy.hydraulic_frequency(0.03, p1, p2, m, tb.cylinder, tb.fluid)
    w_oil = hy.hydraulic_frequency(0.03, p1, p2, m, base.cylinder, base.fluid)
    assert w_air < 0.5 * w_oil  # ~5 bar chambers: the air dominates the compliance
    zeta = tb.friction.viscous / (2 * m * w_air)
    assert oscillation_frequency(r.time, r.v_k) == pytest.approx(w_air * math.sqrt(1 - zeta ** 2), rel=0.02)
    assert oscillation_frequency(r0.time, r0.v_k) > 2 * oscillation_frequency(r.time, r.v_k)
