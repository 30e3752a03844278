"""The rig's sensors: :class:`Sensors` turns the true state into a
:class:`~bbw_mj.signals.Measurement` with the seeded errors of a
:class:`~bbw_mj.params.sensors.SensorConfig` (noise, quantization, clipping, delay)."""

from __future__ import annotations

import numpy as np

from bbw_mj.params.sensors import SensorConfig
from bbw_mj.signals import Measurement


class Sensors:
    """Turns the true state into a :class:`Measurement` with the configured errors."""

    def __init__(self, config: SensorConfig, phi_max: float):
        self.config = config
        self.rng = np.random.default_rng(config.seed)
        self.phi_quantum = phi_max / (2 ** config.pot_bits - 1) if config.pot_bits else 0.0
        self._previous: Measurement | None = None

    def sample(self, time: float, phi: float, p1: float, p2: float, force: float) -> Measurement:
        c = self.config
        if not c.ideal:
            rng = self.rng
            if c.pot_noise:
                phi += rng.normal(0.0, c.pot_noise)
            if self.phi_quantum:
                phi = round(phi / self.phi_quantum) * self.phi_quantum
            if c.pressure_noise:
                sd = c.pressure_noise * c.pressure_full_scale
                p1 += rng.normal(0.0, sd)
                p2 += rng.normal(0.0, sd)
            fs = c.pressure_full_scale
            p1 = min(max(p1, 0.0), fs)
            p2 = min(max(p2, 0.0), fs)
            if c.force_noise:
                force += rng.normal(0.0, c.force_noise)
        m = Measurement(time, phi, p1, p2, force)
        if c.delay_samples:
            prev, self._previous = self._previous, m
            return m if prev is None else prev
        return m
