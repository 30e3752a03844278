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
