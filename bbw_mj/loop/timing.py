"""The simulation loop: physics steps, sampled sensors, held valve command, sinks.

The loop owns timing.  The control period is a whole multiple of the physics
step (checked).  At each sample t_k = k·T it reads the sensors, runs the
reference generator and the controller exactly once, holds the valve command
for the next T (zero-order hold, as on the rig's real-time computer), and
pushes the driver's force (perpendicular to the lever, the scenario's value at
the period's midpoint) onto ``pedal_pad``.  Every sample is recorded into arrays and handed
to the injected sinks (MCAP writer, progress bar).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bbw_mj.errors import ParameterError


@dataclass(frozen=True)
class LoopTiming:
    """Physics step and control period, s."""

    physics_step: float
    control_period: float

    @property
    def substeps(self) -> int:
        return int(round(self.control_period / self.physics_step))

    def __post_init__(self) -> None:
        if not (self.physics_step > 0 and math.isfinite(self.physics_step)):
            raise ParameterError("physics_step", self.physics_step, "> 0 s")
        if not (self.control_period > 0 and math.isfinite(self.control_period)):
            raise ParameterError("control_period", self.control_period, "> 0 s")
        n = self.control_period / self.physics_step
        if n < 1 - 1e-9 or abs(n - round(n)) > 1e-6 * n:
            raise ParameterError("control_period", self.control_period,
                                 f"a whole multiple of the physics step {self.physics_step:g} s",
                                 f"ratio {n:.6g} is not an integer")
