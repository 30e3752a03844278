"""The pedal-feel law, eq. (1), and its implicit online solver (bbw_mj.feel.solver)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.feel.solver import (
    PedalFeel,
    _kernel,
    apply_threshold,
    quasi_static_travel,
    release_threshold,
    simulate_feel,
    static_curves,
)
from bbw_mj.plots.feel import plot_feel_curves

PROFILES = ["conventional", "firm-short", "soft-long"]


@pytest.fixture(scope="module")
def conv():
    return load_feel_profile("conventional")


def raised_cosine(t, t0, t1, a, b):
    x = np.clip((np.asarray(t) - t0) / (t1 - t0), 0.0, 1.0)
    return a + (b - a) * 0.5 * (1.0 - np.cos(np.pi * x))


def brake_force(t):
    """0 → 350 N in 0.15 s, hold, back to 0 over 0.3 s (the fast-apply pattern), N."""
    return np.where(t < 0.4, raised_cosine(t, 0.0, 0.15, 0.0, 350.0),
                    raised_cosine(t, 0.4, 0.7, 350.0, 0.0))


# ------------------------------------------------------------------------ the law


def test_static_curves_reference_numbers(conv):
    s = np.array([0.0, 0.020, 0.072, 0.115])
    ga, gr = static_curves(conv, s)
    np.testing.assert_allclose(ga[1:], [30.0, 140.0, 530.0], rtol=0.02)
    np.testing.assert_allclose(ga - gr, [12.0, 14.2, 27.6, 76.3], atol=0.1)
    np.testing.assert_array_equal(apply_threshold(conv, s), ga)
    np.testing.assert_array_equal(release_threshold(conv, s), gr)
    # eq. (1) by hand at 72 mm
    f = 500 * 0.072 + 6.27 * np.expm1(0.072 / 0.027)
    assert ga[2] == pytest.approx(f + 12 + 0.05 * f, rel=1e-14)
    assert gr[2] == pytest.approx(f - 0.08 * f, rel=1e-14)


@pytest.mark.parametrize("name", PROFILES)
def test_scalar_kernels_match_vectorized_profile(name):
    """The solver's scalar (G, G', d, d') equal the profile functions (both forms)."""
    p = load_feel_profile(name)
    s = np.linspace(0.0, p.s_max, 257)
    for st_, sign, thr in ((p.apply, 1.0, p.apply_threshold), (p.release, -1.0, p.release_threshold)):
        full, fthr = _kernel(st_, sign)
        vals = np.array([full(float(x)) for x in s])
        scale = np.max(np.abs(thr(s)))
        np.testing.assert_allclose(vals[:, 0], thr(s), rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose([fthr(float(x)) for x in s], thr(s), rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(vals[:, 2], st_.damping(s), rtol=1e-12)
        h = 1e-7                                     # slopes against central differences
        num = (thr(s[1:-1] + h) - thr(s[1:-1] - h)) / (2 * h)
        np.testing.assert_allclose(vals[1:-1, 1], num, rtol=1e-5, atol=1e-6 * scale)
        numd = (st_.damping(s[1:-1] + h) - st_.damping(s[1:-1] - h)) / (2 * h)
        np.testing.assert_allclose(vals[1:-1, 3], numd, rtol=1e-5, atol=1e-3)


# -------------------------------------------------------------------- quasi-static


def test_slow_ramp_follows_static_curves(conv):
    """0 → 500 → 0 N at 1.25 N/s: travel within 0.2 mm of the static (play-operator) curves.

    The lag of eq. (1) behind the static curve is d·Ḟ/G'(s)²: 1.7 mm at s = 0 for
    the brief's 25 N/s (20 s ramp), hence the 400 s ramps here (dt = 10 ms).
    """
    T, dt = 400.0, 1e-2
    t = np.arange(1, int(round(2 * T / dt)) + 1) * dt
    F = np.where(t <= T, 500.0 * t / T, 500.0 * (2 * T - t) / T)
    s, v, ph = simulate_feel(conv, F, dt)
    qs = quasi_static_travel(conv, F)
    dev = np.abs(s - qs)
    assert dev.max() < 0.2e-3, dev.max()                       # measured 0.084 mm
    up, down = t <= T, t > T
    ga, gr = static_curves(conv, s)
    mv_up = up & (ph == 1)
    mv_dn = down & (ph == -1)
    assert mv_up.sum() > 0.9 * up.sum() and mv_dn.sum() > 0.8 * down.sum()
    # on the way up the force sits just above G_a, on the way down just below G_r
    assert np.all(F[mv_up] >= ga[mv_up]) and np.max(F[mv_up] - ga[mv_up]) < 1.0
    assert np.all(F[mv_dn] <= gr[mv_dn]) and np.max(gr[mv_dn] - F[mv_dn]) < 1.0
    # at the top the pedal sticks until F falls to G_r(s_top): hysteresis ≈ 76 N
    top = np.argmax(s)
    first_release = top + np.argmax(ph[top:] == -1)
    assert F[first_release] == pytest.approx(float(gr[top]), abs=0.02)
    assert 70.0 < 500.0 - F[first_release] < 80.0
    assert s[-1] < 1e-4


def test_lag_is_d_Fdot_over_Gprime_squared(conv):
    """20 s ramp (25 N/s): travel lag behind G_a⁻¹(F) matches d·Ḟ/G'² within 2 % (30–100 mm)."""
    T, dt = 20.0, 1e-3
    t = np.arange(1, int(round(T / dt)) + 1) * dt
    F = 500.0 * t / T
    s, _, ph = simulate_feel(conv, F, dt)
    qs = quasi_static_travel(conv, F)
    m = (ph == 1) & (s > 0.03) & (s < 0.10)
    h = 1e-7
    gp = (conv.apply_threshold(s[m] + h) - conv.apply_threshold(s[m] - h)) / (2 * h)
    pred = conv.apply.damping(s[m]) * (500.0 / T) / gp ** 2
    ratio = (qs[m] - s[m]) / pred
    assert np.all(np.abs(ratio - 1.0) < 0.02), (ratio.min(), ratio.max())


# --------------------------------------------------------------------------- stick


def test_force_held_inside_stick_band_moves_nothing(conv):
    dt = 1e-4
    pf = PedalFeel(conv)
    for k in range(3000):                       # 0 → 200 N over 0.3 s, then hold 200 N
        pf.step(min(200.0, 200.0 * (k + 1) / 1000), dt)
    s_hold = pf.travel_m
    ga, gr = static_curves(conv, np.array([s_hold]))
    assert gr[0] < 180.0 < ga[0]
    rng = np.random.default_rng(0)
    for k in range(20000):                      # 2 s of 180 ± 10 N, all inside the band
        f = 180.0 + 10.0 * np.sin(2 * np.pi * 7 * k * dt) + rng.uniform(-2, 2)
        s, v = pf.step(f, dt)
        assert s == s_hold and v == 0.0 and pf.phase == "stick"
    s, v = pf.step(float(ga[0]) + 5.0, dt)      # leaving the band on the apply side moves it
    assert s > s_hold and v > 0 and pf.phase == "apply"


@pytest.mark.parametrize("name", PROFILES)
@pytest.mark.parametrize("dt", [1e-2, 1e-5])
def test_no_overshoot_no_chatter(name, dt):
    """Force steps: s moves monotonically towards s_eq, never past it, then sticks."""
    p = load_feel_profile(name)
    pf = PedalFeel(p)
    n = int(round((3.0 if dt >= 1e-3 else 0.4) / dt))
    f_hi = float(p.apply_threshold(0.6 * p.s_max))
    f_mid = 0.5 * float(p.apply_threshold(0.3 * p.s_max))
    for force, sign in ((f_hi, 1), (f_mid, -1), (0.0, -1)):
        prev = pf.travel_m
        moved_opposite = False
        for _ in range(n):
            s, v = pf.step(force, dt)
            assert 0.0 <= s <= p.s_max
            if sign > 0:
                assert float(p.apply_threshold(s)) <= force     # never past equilibrium
                moved_opposite |= s < prev
            else:
                assert float(p.release_threshold(s)) >= force
                moved_opposite |= s > prev
            prev = s
        assert not moved_opposite                               # no sign chatter
    assert pf.travel_m < 0.02 * p.s_max


def test_end_stops(conv):
    pf = PedalFeel(conv)
    for dt in (1e-2, 1e-4):
        pf.reset()
        for _ in range(int(0.5 / dt)):
            s, v = pf.step(5000.0, dt)
        assert s == conv.s_max and v == 0.0 and pf.phase == "stick"
        s, v = pf.step(5000.0, dt)
        assert s == conv.s_max and v == 0.0
        pf.reset(0.0)
        s, v = pf.step(-50.0, dt)                # pulling the pad: it rests at 0
        assert s == 0.0 and v == 0.0
    pf.reset(0.05)
    s, v = pf.step(-1000.0, 1e-2)                # strong pull from 50 mm: clamped at 0
    assert s == 0.0 and v == pytest.approx(-0.05 / 1e-2)
    assert pf.phase == "release"


@pytest.mark.parametrize("name", ["conventional", "soft-long"])
def test_each_step_solves_implicit_euler(name):
    """Moving steps satisfy F = G(s₁) + d(s₁)·(s₁ − s₀)/dt to rounding (exact implicit solve)."""
    p = load_feel_profile(name)
    dt = 1e-3
    t = np.arange(1, 801) * dt
    F = brake_force(t)
    s, v, ph = simulate_feel(p, F, dt)
    ga, gr = static_curves(p, s)
    res_a = F - ga - p.apply.damping(s) * v
    res_r = F - gr - p.release.damping(s) * v
    scale = float(np.max(F))
    assert np.max(np.abs(res_a[ph == 1])) < 1e-9 * scale
    assert np.max(np.abs(res_r[ph == -1])) < 1e-9 * scale
    assert (ph == 1).sum() > 100 and (ph == -1).sum() > 100


def test_first_order_convergence(conv):
    """Richardson: max |s_dt − s_dt/2| halves with dt (order 1.00 ± 0.1), dt = 2 ms … 62.5 µs."""
    T = 0.8

    def run(dt):
        n = int(round(T / dt))
        t = np.arange(1, n + 1) * dt
        return simulate_feel(conv, brake_force(t), dt)[0]

    sols = [run(2e-3 / 2 ** k) for k in range(6)]
    diffs = np.array([np.max(np.abs(a - b[1::2])) for a, b in zip(sols[:-1], sols[1:])])
    orders = np.log2(diffs[:-1] / diffs[1:])
    assert np.all(np.abs(orders - 1.0) < 0.1), orders        # measured 0.96 … 1.00
    assert diffs[-1] < 3e-5                                   # 62.5 µs vs 31 µs: 24 µm


@settings(max_examples=40, deadline=None)
@given(forces=st.lists(st.floats(-100.0, 1500.0), min_size=1, max_size=40),
       dt=st.floats(1e-5, 1e-2), name=st.sampled_from(PROFILES))
def test_random_histories_respect_the_stick_slip_rule(forces, dt, name):
    p = load_feel_profile(name)
    pf = PedalFeel(p)
    for f in forces:
        s0 = pf.travel_m
        ga0, gr0 = float(p.apply_threshold(s0)), float(p.release_threshold(s0))
        s, v = pf.step(f, dt)
        assert 0.0 <= s <= p.s_max and v == pytest.approx((s - s0) / dt, rel=1e-12, abs=1e-300)
        if s > s0:
            assert f > ga0 and float(p.apply_threshold(s)) <= f
        elif s < s0:
            assert f < gr0 and float(p.release_threshold(s)) >= f
        else:
            assert (gr0 <= f <= ga0) or s in (0.0, p.s_max) or abs(f - ga0) < 1e-6 \
                or abs(f - gr0) < 1e-6


def test_api_checks(conv):
    pf = PedalFeel(conv, travel_m=0.03)
    assert pf.travel_m == 0.03 and pf.velocity_mps == 0.0 and pf.phase == "stick"
    assert pf.profile is conv
    with pytest.raises(ValueError):
        pf.reset(0.2)
    with pytest.raises(ValueError):
        pf.step(10.0, 0.0)
    with pytest.raises(ValueError):
        pf.step(float("nan"), 1e-4)
    with pytest.raises(TypeError):
        PedalFeel("conventional")  # type: ignore[arg-type]
    with pytest.raises(AttributeError):
        pf.travel_m = 0.1  # type: ignore[misc]


def test_quasi_static_travel_is_a_play_operator(conv):
    F = np.array([0.0, 100.0, 80.0, 100.0, 150.0, 0.0])
    s = quasi_static_travel(conv, F)
    assert s[0] == 0.0 and s[1] > 0
    assert s[2] == s[1] and s[3] == s[1]        # inside the band: held
    assert s[4] > s[1] and s[5] == 0.0
    ga, _ = static_curves(conv, s[[1, 4]])
    np.testing.assert_allclose(ga, [100.0, 150.0], rtol=1e-6)


def test_plot_feel_curves_writes_png(tmp_path, conv):
    out = plot_feel_curves(conv, tmp_path / "feel.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    s = np.linspace(0, 0.1, 200)
    out2 = plot_feel_curves([conv, load_feel_profile("soft-long")], tmp_path / "two.png",
                            measured=(s, conv.apply_threshold(s)))
    assert out2.stat().st_size > 20_000


# ------------------------------------------------------------------ compiled step


def _python_solver(profile):
    """The solver as plain Python (its form before it was compiled): the frozen reference."""
    import math
    from bisect import bisect_right

    def kernel(st, sign):
        if st.form == "parametric":
            k0, fe, inv_se = st.k0, st.F_e, 1.0 / st.s_e
            cf, c0, d0, d2n = 1.0 + sign * st.c_fc, sign * st.Fc0, st.d0, st.d2 / st.s_n ** 2

            def full(s):
                e = math.exp(s * inv_se)
                return ((k0 * s + fe * (e - 1.0)) * cf + c0, (k0 + fe * inv_se * e) * cf,
                        d0 + d2n * s * s, 2.0 * d2n * s)
            return full
        pf, pd, pc = st.interpolators
        x = [float(v) for v in pf.x]
        cg, cd = pf.c + sign * pc.c, pd.c
        g_end = float(st.spring_force_N[-1] + sign * st.coulomb_force_N[-1])
        d_end = float(st.damping_Ns_per_m[-1])

        def full(s):
            if s >= x[-1]:
                return g_end, 0.0, d_end, 0.0
            i = min(max(bisect_right(x, s) - 1, 0), len(x) - 2)
            t = s - x[i]
            a, b, c, d = (float(v) for v in cg[:, i])
            p, q, r, u = (float(v) for v in cd[:, i])
            return (((a * t + b) * t + c) * t + d, (3.0 * a * t + 2.0 * b) * t + c,
                    ((p * t + q) * t + r) * t + u, (3.0 * p * t + 2.0 * q) * t + r)
        return full

    ka, kr = kernel(profile.apply, 1.0), kernel(profile.release, -1.0)

    def solve(full, s0, F, dt, lo, hi, lo_known, hi_known):
        G, Gp, d, dp = full(s0)
        x = s0 - dt * (G - F) / (d + dt * Gp)
        applying = lo_known
        if (x <= s0) if applying else (x >= s0):
            return s0
        for _ in range(60):
            if x >= hi or x <= lo:
                end = hi if x >= hi else lo
                if not (hi_known if x >= hi else lo_known):
                    G, Gp, d, dp = full(end)
                    g = d * (end - s0) + dt * (G - F)
                    if (g <= 0.0) if end == hi else (g >= 0.0):
                        return end
                    if end == hi:
                        hi_known = True
                    else:
                        lo_known = True
                x = 0.5 * (lo + hi)
            G, Gp, d, dp = full(x)
            g = d * (x - s0) + dt * (G - F)
            if g > 0.0:
                hi, hi_known = x, True
            elif g < 0.0:
                lo, lo_known = x, True
            else:
                break
            gp = dp * (x - s0) + d + dt * Gp
            xn = x - g / gp if gp > 0.0 else 0.5 * (lo + hi)
            if abs(xn - x) <= 1e-14 or hi - lo <= 1e-14:
                break
            x = xn
        if applying:
            return x if G <= F else lo
        return x if G >= F else hi

    state = {"s": 0.0}

    def step(F, dt):
        s0, smax = state["s"], profile.s_max
        if F > ka(s0)[0] and s0 < smax:
            s1 = solve(ka, s0, F, dt, s0, smax, True, False)
        elif F < kr(s0)[0] and s0 > 0.0:
            s1 = solve(kr, s0, F, dt, 0.0, s0, False, True)
        else:
            return s0, 0.0, "stick"
        state["s"] = s1
        return s1, (s1 - s0) / dt, "apply" if s1 > s0 else ("release" if s1 < s0 else "stick")
    return step


@pytest.mark.parametrize("name", PROFILES)
def test_compiled_step_equals_the_python_solver_bit_for_bit(name):
    """pedal_feel_step (through PedalFeel and in a compiled loop) = the plain-Python solver."""
    p = load_feel_profile(name)
    rng = np.random.default_rng(7)
    for dt in (1e-4, 3e-3, 0.04):
        F = np.concatenate([np.cumsum(rng.normal(size=1500)) * 10.0 + 60.0,
                            rng.uniform(-100.0, 3000.0, 300), np.full(200, 5000.0),
                            np.full(200, -80.0)])
        ref = _python_solver(p)
        pf = PedalFeel(p)
        want = [ref(f, dt) for f in F.tolist()]
        got = [(*pf.step(f, dt), pf.phase) for f in F.tolist()]
        assert got == want
        s, v, ph = simulate_feel(p, F, dt)
        assert s.tolist() == [w[0] for w in want] and v.tolist() == [w[1] for w in want]
        assert ph.tolist() == [{"apply": 1, "release": -1, "stick": 0}[w[2]] for w in want]


def test_compiled_kernel_is_eq1_by_hand(conv):
    """feel_kernel on the parametric block: eq. (1)'s G, G', d, d' in the same operations."""
    import math

    from bbw_mj.feel.solver import FEEL_APPLY, FEEL_RELEASE, feel_kernel, pedal_feel_params
    params = pedal_feel_params(conv)
    for sign, st_, slot in ((1.0, conv.apply, FEEL_APPLY), (-1.0, conv.release, FEEL_RELEASE)):
        for s in np.linspace(0.0, conv.s_max, 101).tolist():
            e = math.exp(s * (1.0 / st_.s_e))
            G = (st_.k0 * s + st_.F_e * (e - 1.0)) * (1.0 + sign * st_.c_fc) + sign * st_.Fc0
            Gp = (st_.k0 + st_.F_e * (1.0 / st_.s_e) * e) * (1.0 + sign * st_.c_fc)
            d2n = st_.d2 / st_.s_n ** 2
            assert feel_kernel(params, int(params[slot]), s) == (G, Gp, st_.d0 + d2n * s * s,
                                                                 2.0 * d2n * s)


def test_phase_codes_and_state_array(conv):
    from bbw_mj.feel.solver import FEEL_S, PHASE_APPLY, PHASE_NAMES, PHASE_RELEASE, PHASE_STICK
    assert [PHASE_NAMES[c] for c in (PHASE_APPLY, PHASE_RELEASE, PHASE_STICK)] == \
        ["apply", "release", "stick"]
    pf = PedalFeel(conv)
    pf.step(300.0, 1e-3)
    assert pf.phase == "apply" and pf.phase_code == PHASE_APPLY
    assert pf.state_array[FEEL_S] == pf.travel_m and type(pf.travel_m) is float
    pf.step(0.0, 1e-3)
    assert pf.phase == "release" and pf.phase_code == PHASE_RELEASE
    with pytest.raises(ValueError):
        simulate_feel(conv, [1.0, float("inf")], 1e-3)
