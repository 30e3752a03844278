"""Sensor imperfections: resolution, noise, range, delay, seeding."""

from __future__ import annotations

import numpy as np
import pytest

from bbw_mj.errors import ParameterError
from bbw_mj.params.sensors import SensorConfig
from bbw_mj.rig.sensors import Sensors


def test_ideal_is_exact():
    s = Sensors(SensorConfig(), phi_max=0.5)
    m = s.sample(0.1, 0.123456789, 40e5, 30e5, 123.4)
    assert (m.pedal_angle, m.p1, m.p2, m.pad_force) == (0.123456789, 40e5, 30e5, 123.4)


def test_potentiometer_resolution():
    s = Sensors(SensorConfig(pot_bits=12), phi_max=0.5)
    q = 0.5 / 4095
    phis = np.linspace(0.0, 0.5, 977)
    out = np.array([s.sample(0, p, 0, 0, 0).pedal_angle for p in phis])
    np.testing.assert_allclose(out / q, np.round(out / q), atol=1e-9)
    assert np.abs(out - phis).max() <= q / 2 + 1e-15
    assert len(np.unique(out)) > 900  # the whole range is covered


def test_pressure_noise_and_range():
    cfg = SensorConfig(pressure_noise=0.001, pressure_full_scale=200e5, seed=3)
    s = Sensors(cfg, phi_max=0.5)
    p = np.array([s.sample(0, 0, 50e5, 50e5, 0).p1 for _ in range(20000)])
    assert p.std() == pytest.approx(0.001 * 200e5, rel=0.03)
    assert p.mean() == pytest.approx(50e5, abs=3 * 2e4 / np.sqrt(20000) * 2)
    high = s.sample(0, 0, 250e5, -1e5, 0)
    assert high.p1 <= 200e5 and high.p2 >= 0.0


def test_one_sample_delay():
    s = Sensors(SensorConfig(delay_samples=1), phi_max=0.5)
    a = s.sample(0.0, 0.1, 1, 2, 3)
    b = s.sample(0.1, 0.2, 4, 5, 6)
    assert a.pedal_angle == 0.1          # nothing older yet
    assert b.pedal_angle == 0.1 and b.time == 0.0


def test_seeded_and_reproducible():
    cfg = SensorConfig(force_noise=1.0, seed=11)
    a = [Sensors(cfg, 0.5).sample(0, 0, 0, 0, 100).pad_force for _ in range(3)]
    s1, s2 = Sensors(cfg, 0.5), Sensors(cfg, 0.5)
    x = [s1.sample(0, 0, 0, 0, 100).pad_force for _ in range(50)]
    y = [s2.sample(0, 0, 0, 0, 100).pad_force for _ in range(50)]
    assert x == y and len(set(x)) == 50 and a[0] == x[0]


def test_bad_config():
    with pytest.raises(ParameterError, match="pot_bits"):
        SensorConfig(pot_bits=40)
    with pytest.raises(ParameterError, match="pressure_noise"):
        SensorConfig(pressure_noise=-0.1)
    with pytest.raises(ParameterError, match="delay_samples"):
        SensorConfig(delay_samples=2)


# ---------------------------------------------------------------- compiled block


def reference_sample(cfg, rng, phi_quantum, previous, time, phi, p1, p2, force):
    """The sensor model as plain Python on numpy's Generator (the code before it was
    compiled); ``previous`` is a one-element list holding the delayed sample."""
    if not cfg.ideal:
        if cfg.pot_noise:
            phi += rng.normal(0.0, cfg.pot_noise)
        if phi_quantum:
            phi = round(phi / phi_quantum) * phi_quantum
        if cfg.pressure_noise:
            sd = cfg.pressure_noise * cfg.pressure_full_scale
            p1 += rng.normal(0.0, sd)
            p2 += rng.normal(0.0, sd)
        fs = cfg.pressure_full_scale
        p1 = min(max(p1, 0.0), fs)
        p2 = min(max(p2, 0.0), fs)
        if cfg.force_noise:
            force += rng.normal(0.0, cfg.force_noise)
    m = (time, phi, p1, p2, force)
    if cfg.delay_samples:
        prev, previous[0] = previous[0], m
        return m if prev is None else prev
    return m


def fields(m):
    return m.time, m.pedal_angle, m.p1, m.p2, m.pad_force


def sensor_configs(reference_testbed):
    from bbw_mj.params.presets import realistic
    return [SensorConfig(), SensorConfig(pot_bits=12), SensorConfig(pot_noise=1e-4, seed=2),
            SensorConfig(pressure_noise=0.001, seed=3), SensorConfig(pressure_full_scale=60e5),
            SensorConfig(force_noise=1.0, seed=11), SensorConfig(delay_samples=1),
            realistic(reference_testbed).sensors,
            SensorConfig(pot_bits=10, pot_noise=2e-4, pressure_full_scale=100e5,
                         pressure_noise=0.002, force_noise=0.5, delay_samples=1, seed=7)]


def test_compiled_sensors_equal_the_python_model_bit_for_bit(reference_testbed):
    """Same numbers and the same random stream as numpy's Generator, draw for draw."""
    phi_max = reference_testbed.geometry.phi_max
    gen = np.random.default_rng(123)
    n = 4000
    t = np.arange(n) * 1e-4
    phi = gen.uniform(-0.01, phi_max + 0.01, n)
    phi[::7] = gen.uniform(-1e-4, 1e-4, phi[::7].size)   # around 0: round(−x) is +0
    p1, p2 = gen.uniform(-5e5, 250e5, (2, n))
    force = gen.uniform(-10.0, 700.0, n)
    for cfg in sensor_configs(reference_testbed):
        sens = Sensors(cfg, phi_max)
        rng = np.random.default_rng(cfg.seed)
        q = phi_max / (2 ** cfg.pot_bits - 1) if cfg.pot_bits else 0.0
        previous = [None]
        got = np.array([fields(sens.sample(*row)) for row in zip(t, phi, p1, p2, force)])
        want = np.array([reference_sample(cfg, rng, q, previous, *row)
                         for row in zip(t, phi, p1, p2, force)], dtype=float)
        assert got.view(np.uint64).tolist() == want.view(np.uint64).tolist(), cfg
        assert sens.rng.bit_generator.state == rng.bit_generator.state, cfg


def test_normal_is_numpys_generator():
    """sensors.normal draws Generator.normal's numbers (ziggurat tail included)."""
    from bbw_mj.rig.sensors import bit_generator_pointers, normal
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    ptrs = bit_generator_pointers(a)
    got = np.array([normal(ptrs, 2.5) for _ in range(30000)])
    want = np.array([b.normal(0.0, 2.5) for _ in range(30000)])
    assert got.view(np.uint64).tolist() == want.view(np.uint64).tolist()
    assert np.abs(want).max() > 3.4 * 2.5        # the tail (|x| > 3.44) was drawn
    assert a.bit_generator.state == b.bit_generator.state


def test_sensor_arrays_layout():
    from bbw_mj.rig import sensors as S
    cfg = SensorConfig(pot_bits=12, pot_noise=1e-4, pressure_full_scale=100e5,
                       pressure_noise=0.001, force_noise=0.5, delay_samples=1)
    p = S.sensor_params(cfg, 0.5)
    assert p.shape == (S.N_PARAMS,) and not p.flags.writeable
    assert (p[S.NOISY], p[S.POT_NOISE], p[S.PHI_QUANTUM], p[S.PRESSURE_SD], p[S.FULL_SCALE],
            p[S.FORCE_NOISE], p[S.DELAY]) == (1.0, 1e-4, 0.5 / 4095, 0.001 * 100e5, 100e5, 0.5, 1.0)
    assert S.sensor_params(SensorConfig(), 0.5)[S.NOISY] == 0.0
    state = S.sensor_state()
    rng = S.bit_generator_pointers(np.random.default_rng(0))
    first = S.sensor_sample(p, state, rng, 0.0, 0.1, 1e5, 2e5, 3.0)
    assert state[S.HELD] == 1.0 and state[S.HELD_TIME] == 0.0
    second = S.sensor_sample(p, state, rng, 1e-4, 0.2, 1e5, 2e5, 3.0)
    assert second == first and state[S.HELD_TIME] == 1e-4
