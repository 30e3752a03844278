"""Sensor configuration of the rig: resolutions, noise, delay and the noise seed (SI).

The models that apply it are :class:`bbw_mj.rig.sensors.Sensors`.
"""

from __future__ import annotations

from dataclasses import dataclass

from bbw_mj.errors import ParameterError
from bbw_mj.params.fields import check_fields, option, quantity


@dataclass(frozen=True)
class SensorConfig:
    """Imperfections of the rig's sensors; the defaults are ideal sensors."""

    pot_bits: int = option("potentiometer ADC resolution over [0, φ_max] (0 = ideal)",
                           default=0, ge=0, le=24)
    pot_noise: float = quantity("rad", "potentiometer noise, standard deviation", ge=0.0,
                                le=0.1, default=0.0)
    pressure_full_scale: float = quantity("Pa", "pressure sensor range [0, full scale]; "
                                          "readings are clipped to it", gt=0.0, le=1e8,
                                          default=200e5)
    pressure_noise: float = quantity("1", "pressure noise, standard deviation as a fraction "
                                     "of full scale (0.001 = 0.1 % FS)", ge=0.0, le=0.1,
                                     default=0.0)
    force_noise: float = quantity("N", "strain-gauge noise, standard deviation", ge=0.0,
                                  le=100.0, default=0.0)
    delay_samples: int = option("computation delay: the controller sees the sample "
                                "taken this many periods earlier (0 or 1)", default=0,
                                ge=0, le=1)
    seed: int = option("seed of the noise generator", default=0, ge=0)

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("pot_bits", "delay_samples", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ParameterError(name, v, "an integer", "wrong type")

    @property
    def ideal(self) -> bool:
        return (self.pot_bits == 0 and self.pot_noise == 0.0 and self.pressure_noise == 0.0
                and self.force_noise == 0.0 and self.delay_samples == 0)
