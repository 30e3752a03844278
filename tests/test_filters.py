"""State-variable and derivative filters: exact discretization, derivatives, poles, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from bbw_mj.errors import ParameterError
from bbw_mj.physics.filters import DerivativeFilter, StateVariableFilter, filter_poles


def run(filt, u):
    return np.array([np.array(filt.step(float(x))) for x in u])


def taylor_of_H(poles, K):
    """Coefficients h_k of H(s) = Π(−p)/Π(s − p) = Σ h_k s^k (unity DC gain)."""
    a = np.real(np.poly(poles))[::-1]              # ascending: a_0 = a_n of the monic poly
    h = np.zeros(K)
    h[0] = 1.0
    for k in range(1, K):
        h[k] = -sum(a[j] * h[k - j] for j in range(1, min(k, a.size - 1) + 1)) / a[0]
    return h


def critical_step_derivative(n, w, t, j):
    """j-th derivative of the continuous step response of (ω/(s+ω))^n (analytic)."""
    if j == 0:
        return 1.0 - np.exp(-w * t) * sum((w * t) ** k / math.factorial(k) for k in range(n))
    # y' = ω^n t^(n−1) e^(−ωt)/(n−1)!; Leibniz for the (j−1)-th derivative of t^p e^(−ωt)
    p, m = n - 1, j - 1
    tot = 0.0
    for i in range(0, min(m, p) + 1):
        tot = tot + math.comb(m, i) * (math.factorial(p) / math.factorial(p - i)) \
            * t ** (p - i) * (-w) ** (m - i)
    return w ** n * tot * np.exp(-w * t) / math.factorial(p)


def scaled_ss(filt, w):
    """Continuous state space in z_k = y^(k)/ω^k (well conditioned for scipy.signal)."""
    n = filt.A.shape[0]
    T = w ** np.arange(n)
    Az = filt.A * T[None, :] / T[:, None]
    Bz = filt.B / T
    return signal.StateSpace(Az, Bz[:, None], np.eye(n), np.zeros((n, 1))), T


# ------------------------------------------------------------------------- step response


@pytest.mark.parametrize("order", [2, 3, 4, 5, 8])
def test_critical_step_response_equals_continuous(order):
    """ZOH is exact for a step: every derivative equals the analytic one to 1e-9 (rel. to peak)."""
    f = StateVariableFilter(order, 100.0, 1e-4)
    w = 2 * np.pi * 100.0
    X = run(f, np.ones(600))
    t = np.arange(1, 601) * 1e-4
    for j in range(order):
        ref = critical_step_derivative(order, w, t, j)
        assert np.max(np.abs(X[:, j] - ref)) <= 1e-9 * np.max(np.abs(ref)), j
    assert np.all(np.diff(X[:, 0]) >= 0) and X[:, 0].max() <= 1.0 + 1e-15   # no overshoot


@pytest.mark.parametrize("order", [2, 4, 6])
def test_butterworth_step_response_equals_scipy(order):
    f = StateVariableFilter(order, 100.0, 1e-4, kind="butterworth")
    w = 2 * np.pi * 100.0
    X = run(f, np.ones(600))
    sys, T = scaled_ss(f, w)
    t = np.arange(0, 601) * 1e-4
    _, y = signal.step(sys, T=t)
    ref = y[1:] * T
    err = np.max(np.abs(X - ref), axis=0) / np.max(np.abs(ref), axis=0)
    assert np.all(err <= 1e-9), err
    assert X[:, 0].max() > 1.0                     # Butterworth overshoots (critical does not)


def test_foh_response_equals_lsim_with_linear_interpolation():
    f = StateVariableFilter(4, 100.0, 1e-4, hold="foh")
    w = 2 * np.pi * 100.0
    rng = np.random.default_rng(3)
    u = np.cumsum(rng.normal(size=800))
    X = run(f, u)
    sys, T = scaled_ss(f, w)
    t = np.arange(801) * 1e-4
    _, y, _ = signal.lsim(sys, np.concatenate([[0.0], u]), t, interp=True)
    ref = y[1:] * T
    err = np.max(np.abs(X - ref), axis=0) / np.max(np.abs(ref), axis=0)
    assert np.all(err <= 1e-9), err


def test_derivative_filter_step_response():
    for z in (1 / math.sqrt(2), 1.0):
        d = DerivativeFilter(200.0, 1e-4, damping=z)
        X = run(d, 100.0 * np.ones(400))
        w = 2 * np.pi * 200.0
        sys, T = scaled_ss(d, w)
        _, y = signal.step(sys, T=np.arange(401) * 1e-4)
        ref = 100.0 * y[1:] * T
        err = np.max(np.abs(X - ref), axis=0) / np.max(np.abs(ref), axis=0)
        assert np.all(err <= 1e-9), err


# ----------------------------------------------------------------------- DC gain, poles


@pytest.mark.parametrize("kind", ["critical", "butterworth"])
@pytest.mark.parametrize("order", [2, 4, 7])
def test_dc_gain_and_poles(kind, order):
    f = StateVariableFilter(order, 80.0, 2e-4, kind=kind)
    w = 2 * np.pi * 80.0
    assert f.dc_gain == pytest.approx(1.0, abs=1e-12)
    X = run(f, np.full(3000, 2.5))
    assert X[-1, 0] == pytest.approx(2.5, rel=1e-12)
    assert np.all(np.abs(X[-1, 1:] / w ** np.arange(1, order)) < 1e-9)   # derivatives settle
    want = filter_poles(order, w, kind)
    # continuous characteristic polynomial (companion row) = Π(s − p)
    den = np.real(np.poly(want))
    np.testing.assert_allclose(-f.A[-1, ::-1], den[1:], rtol=1e-12)
    # discrete poles exp(p·dt)
    zs = np.exp(want * 2e-4)
    if kind == "butterworth":
        got = np.sort_complex(np.linalg.eigvals(f.Ad))
        np.testing.assert_allclose(got, np.sort_complex(zs), atol=1e-9)
        assert np.all(np.real(want) < 0) and np.allclose(np.abs(want), w)
    else:   # repeated pole: (Ad − z·I)^n = 0 (eigvals of a defective matrix are ill-posed)
        z = float(np.real(zs[0]))
        T = w ** np.arange(order)
        Adz = f.Ad * T[None, :] / T[:, None]            # O(1) entries in scaled coordinates
        M = np.linalg.matrix_power(Adz - z * np.eye(order), order)
        assert np.max(np.abs(M)) < 1e-12
        assert np.allclose(want, -w)
    d = DerivativeFilter(200.0, 1e-4, damping=0.5)
    assert d.dc_gain == pytest.approx(1.0, abs=1e-12)
    p = np.sort_complex(d.poles)
    np.testing.assert_allclose(np.abs(p), 2 * np.pi * 200.0, rtol=1e-12)
    np.testing.assert_allclose(-np.real(p) / np.abs(p), 0.5, rtol=1e-12)


# ------------------------------------------------------------ derivatives of an input


def sine_response(filt, omega, t, j, delay=0.0, gain=1.0):
    """j-th derivative of the continuous filter's steady response to sin(Ωt)."""
    den = np.real(np.poly(filt.poles))
    H = den[-1] / np.polyval(den, 1j * omega)
    return np.imag((1j * omega) ** j * H * gain * np.exp(1j * omega * (t - delay)))


@pytest.mark.parametrize("kind", ["critical", "butterworth"])
def test_sine_derivatives_match_continuous_filter(kind):
    """10 Hz sine through the 4th-order 100 Hz filter, dt = 1e-4 s, after 0.2 s of transient.

    ZOH: y, y', y'' match the continuous filter of the held input (half-sample delay dt/2
    and gain sinc(Ω·dt/2)) within 2e-6 relative; the top state y''' carries the
    staircase term −ω⁴·dt²/12·u̇(t − dt/2) (3.4 % here), matching that prediction within 1 %.
    FOH: every state matches the smooth-input continuous filter within 1e-5.
    """
    dt, om = 1e-4, 2 * np.pi * 10.0
    k = np.arange(5000)
    u = np.sin(om * k * dt)
    w = 2 * np.pi * 100.0
    f = StateVariableFilter(4, 100.0, dt, kind=kind)
    X = run(f, u)
    t = (k + 1) * dt
    m = t > 0.2
    g = np.sinc(om * dt / 2 / np.pi)
    for j in range(3):
        ref = sine_response(f, om, t, j, dt / 2, g)
        assert np.max(np.abs(X[m, j] - ref[m])) < 2e-6 * np.max(np.abs(ref)), j
    ref3 = sine_response(f, om, t, 3, dt / 2, g)
    pred = -(w ** 4) * dt ** 2 / 12 * om * np.cos(om * (t - dt / 2))   # −a_n·dt²/12·u̇(t − dt/2)
    np.testing.assert_allclose(X[m, 3] - ref3[m], pred[m], atol=0.01 * np.max(np.abs(pred)))
    ff = StateVariableFilter(4, 100.0, dt, kind=kind, hold="foh")
    Xf = run(ff, u)
    tf = k * dt
    for j in range(4):
        ref = sine_response(ff, om, tf, j)
        assert np.max(np.abs(Xf[m, j] - ref[m])) < 1e-5 * np.max(np.abs(ref)), j


def test_jerk_of_slow_sine_needs_order_5_or_foh():
    """1 Hz sine: jerk error (rel.) 3.3 with order 4 ZOH, < 2e-3 with order 5, < 2e-5 with FOH."""
    dt, om = 1e-4, 2 * np.pi * 1.0
    k = np.arange(15000)
    u = np.sin(om * k * dt)
    errs = {}
    for order, hold in ((4, "zoh"), (5, "zoh"), (4, "foh")):
        f = StateVariableFilter(order, 100.0, dt, hold=hold)
        X = run(f, u)
        t = (k + 1) * dt if hold == "zoh" else k * dt
        d, g = (dt / 2, np.sinc(om * dt / 2 / np.pi)) if hold == "zoh" else (0.0, 1.0)
        ref = sine_response(f, om, t, 3, d, g)
        m = t > 0.5
        errs[(order, hold)] = np.max(np.abs(X[m, 3] - ref[m])) / np.max(np.abs(ref))
    assert 3.0 < errs[(4, "zoh")] < 3.6
    assert errs[(5, "zoh")] < 2e-3
    assert errs[(4, "foh")] < 2e-5


@pytest.mark.parametrize("hold", ["zoh", "foh"])
def test_polynomial_input_derivatives(hold):
    """u = 0.01 + 0.2t + 0.5t² − 0.3t³: states match Σ h_k u^(k+j)(t − delay) (series of H at 0)."""
    dt = 1e-4
    f = StateVariableFilter(4, 100.0, dt, hold=hold)
    c = np.polynomial.Polynomial([0.01, 0.2, 0.5, -0.3])
    k = np.arange(6000)
    X = run(f, c(k * dt))
    t = (k + 1) * dt if hold == "zoh" else k * dt
    delay = dt / 2 if hold == "zoh" else 0.0
    h = taylor_of_H(f.poles, 4)
    m = t > 0.3
    top = 3 if hold == "zoh" else 4                # ZOH: the top state is checked separately
    for j in range(top):
        ref = sum(h[q] * c.deriv(q + j)(t[m] - delay) for q in range(4 - j))
        assert np.max(np.abs(X[m, j] - ref)) < 1e-4 * np.max(np.abs(ref)), j
    # slow input: y ≈ u delayed by the group delay n/ω, derivatives likewise (≤ 0.1 %)
    tau = 4 / (2 * np.pi * 100.0)
    for j in range(3):
        ref = c.deriv(j)(t[m] - delay - tau) if j else c(t[m] - delay - tau)
        assert np.max(np.abs(X[m, j] - ref)) < 1e-3 * np.max(np.abs(ref)) + 1e-4, j


@pytest.mark.parametrize("hold, bounds", [("zoh", (2.0e-3, 2.0e-3, 2.0e-3)),
                                          ("foh", (1e-5, 1e-5, 1e-5, 1e-5))])
def test_halving_dt_changes_outputs_little(hold, bounds):
    """10 Hz sine at dt = 1e-4 and 5e-5 s, compared at common instants after 0.2 s.

    ZOH: the half-sample delay changes by dt/4, so y…y'' move by about Ω·dt/4 = 1.6e-3
    (bound 2e-3); FOH: ≤ 1e-5 for every state (measured 2.5e-6 … 2.9e-6).
    """
    om = 2 * np.pi * 10.0
    out = []
    for dt in (1e-4, 5e-5):
        f = StateVariableFilter(4, 100.0, dt, hold=hold)
        n = int(round(0.5 / dt))
        out.append(run(f, np.sin(om * np.arange(n) * dt)))
    a, b = out[0], out[1][1::2] if hold == "zoh" else out[1][::2]   # same instants
    m = np.arange(a.shape[0]) * 1e-4 > 0.2
    for j, bound in enumerate(bounds):
        rel = np.max(np.abs(a[m, j] - b[m, j])) / np.max(np.abs(a[m, j]))
        assert rel < bound, (j, rel)


def test_derivative_filter_of_force():
    """dF/dt of a 5 Hz, 100 N sine and of a 1000 N/s ramp."""
    dt = 1e-4
    d = DerivativeFilter(200.0, dt)
    om = 2 * np.pi * 5.0
    k = np.arange(6000)
    X = run(d, 100.0 * np.sin(om * k * dt))
    t = (k + 1) * dt
    m = t > 0.1
    g = np.sinc(om * dt / 2 / np.pi)
    for j in range(2):
        ref = 100.0 * sine_response(d, om, t, j, dt / 2, g)
        tol = 1e-7 if j == 0 else 2e-3            # derivative = top state: −ω²dt²/12 = 1.3e-3
        assert np.max(np.abs(X[m, j] - ref[m])) < tol * np.max(np.abs(ref)) + 1e-9, j
    w = 2 * np.pi * 200.0
    for hold, expected in (("zoh", 1000.0 * (1 - (w * dt) ** 2 / 12)), ("foh", 1000.0)):
        d = DerivativeFilter(200.0, dt, hold=hold)
        for i in range(3000):
            y, yd = d.step(1000.0 * i * dt)
        assert yd == pytest.approx(expected, rel=5e-7)
        assert d.derivative == yd and d.value == y and np.array_equal(d.state, [y, yd])


# ---------------------------------------------------------------------------- API, checks


def test_step_returns_fresh_read_only_arrays():
    f = StateVariableFilter()
    f.reset(0.02)
    a = f.step(0.03)
    b = f.step(0.03)
    assert not a.flags.writeable and a is not b and f.state is b
    with pytest.raises(ValueError):
        a[0] = 1.0
    a_copy = a.copy()
    f.step(0.05)
    assert np.array_equal(a, a_copy)
    s = f.reset(0.07)
    assert np.array_equal(s, [0.07, 0, 0, 0])
    np.testing.assert_allclose(f.step(0.07), [0.07, 0, 0, 0], rtol=0, atol=1e-15)  # at rest


@pytest.mark.parametrize("kwargs, field", [
    (dict(order=1), "order"), (dict(order=9), "order"), (dict(order=4.0), "order"),
    (dict(bandwidth_hz=0.0), "bandwidth_hz"), (dict(bandwidth_hz=-5.0), "bandwidth_hz"),
    (dict(bandwidth_hz=5000.0), "bandwidth_hz"), (dict(dt_s=0.0), "dt_s"),
    (dict(dt_s=-1e-4), "dt_s"), (dict(kind="bessel"), "kind"), (dict(hold="poly"), "hold"),
    (dict(bandwidth_hz=float("nan")), "bandwidth_hz"),
])
def test_state_variable_filter_validation(kwargs, field):
    with pytest.raises(ParameterError) as info:
        StateVariableFilter(**kwargs)
    assert info.value.field == field and field in str(info.value)
    if kwargs.get("bandwidth_hz") == 5000.0:
        assert "Nyquist" in str(info.value)
    if field == "order" and kwargs["order"] != 4.0:
        assert "jerk" not in str(info.value) and "2 <= x <= 8" in str(info.value)


@pytest.mark.parametrize("kwargs, field", [
    (dict(damping=0.0), "damping"), (dict(bandwidth_hz=6000.0), "bandwidth_hz"),
    (dict(dt_s=2.0), "dt_s"), (dict(hold="x"), "hold"),
])
def test_derivative_filter_validation(kwargs, field):
    with pytest.raises(ParameterError) as info:
        DerivativeFilter(**kwargs)
    assert info.value.field == field


# ------------------------------------------------------------------ compiled step


def _numpy_step(f, x, u_prev, u):
    """The step in its numpy form (what the classes computed before the compiled step)."""
    if f.hold == "foh":
        y = f.Ad @ x
        y += f.B0 * u_prev
        y += f.B1 * u
        return y
    y = f.Ad @ x
    y += f.Bd * u
    return y


@pytest.mark.parametrize("hold", ["zoh", "foh"])
@pytest.mark.parametrize("kind", ["critical", "butterworth"])
def test_compiled_step_is_the_numpy_step_bit_for_bit(kind, hold):
    """state_variable_filter_step = Ad·x (+ B0·u⁻) + B1·u in numpy, exactly, orders 2..8."""
    from bbw_mj.physics.filters import SVF_U, SVF_X, state_variable_filter_step
    rng = np.random.default_rng(11)
    for order in range(2, 9):
        f = StateVariableFilter(order, 120.0, 1e-4, kind=kind, hold=hold)
        u = np.cumsum(rng.normal(size=400)) * 0.01
        f.reset(u[0])
        x, u_prev = f.state.copy(), float(u[0])
        state = f.state_array.copy()             # a second, independent state
        for uk in u.tolist():
            x = _numpy_step(f, x, u_prev, uk)
            u_prev = uk
            got = f.step(uk)
            state_variable_filter_step(f.params_array, state, uk)
            assert np.array_equal(got, x), (order, uk)
            assert np.array_equal(state[SVF_X:SVF_X + order], x)
        if hold == "foh":
            assert f.state_array[SVF_U] == u_prev == state[SVF_U]   # the previous input


@pytest.mark.parametrize("hold", ["zoh", "foh"])
def test_derivative_filter_compiled_step_is_the_scalar_formula(hold):
    from bbw_mj.physics.filters import derivative_filter_reset, derivative_filter_step
    d = DerivativeFilter(150.0, 1e-4, damping=0.8, hold=hold)
    (a, b), (c, e) = d.Ad.tolist()
    e0, f0 = d.B0.tolist()
    e1, f1 = d.B1.tolist()
    rng = np.random.default_rng(5)
    u = (np.cumsum(rng.normal(size=500)) * 3.0).tolist()
    d.reset(u[0])
    state = d.state_array.copy()
    derivative_filter_reset(state, u[0])
    y, yd, up = u[0], 0.0, u[0]
    for uk in u:
        y, yd = a * y + b * yd + e0 * up + e1 * uk, c * y + e * yd + f0 * up + f1 * uk
        up = uk
        assert d.step(uk) == (y, yd)
        assert derivative_filter_step(d.params_array, state, uk) == (y, yd)
    assert (d.value, d.derivative) == (y, yd) and type(d.value) is float


def test_compiled_steps_run_from_compiled_code():
    """The steps are callable in nopython code (a compiled loop) with the same results."""
    from bbw_mj.jit import jit
    from bbw_mj.physics.filters import (SVF_X, derivative_filter_step,
                                        state_variable_filter_reset, state_variable_filter_step)

    @jit
    def loop(sp, ss, dp, ds, u, out):
        state_variable_filter_reset(sp, ss, u[0])
        for k in range(u.size):
            state_variable_filter_step(sp, ss, u[k])
            y, yd = derivative_filter_step(dp, ds, ss[SVF_X])
            out[k, 0] = ss[SVF_X + 1]
            out[k, 1] = y
            out[k, 2] = yd

    f = StateVariableFilter(5, 90.0, 1e-4, hold="foh")
    d = DerivativeFilter(200.0, 1e-4)
    u = np.sin(np.arange(300) * 0.01) * 0.05
    out = np.empty((u.size, 3))
    loop(f.params_array, f.state_array.copy(), d.params_array, d.state_array.copy(), u, out)
    f.reset(u[0])
    want = []
    for uk in u.tolist():
        x = f.step(uk)
        want.append((x[1], *d.step(float(x[0]))))
    assert np.array_equal(out, np.array(want))
