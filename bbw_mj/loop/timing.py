"""The loop's timing: the control period is a whole multiple of the physics step.

This is the one place the check lives.  :class:`LoopTiming` holds a checked
(physics step, control period) pair and the number of physics steps per period;
:func:`substeps_per_period` is the same check for callers that only need the
count (a run or a study validating its settings before it simulates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from bbw_mj.errors import ParameterError


#: Most physics steps per control period (1 µs control at 1 ps steps; far beyond use).
MAX_SUBSTEPS = 1_000_000


@dataclass(frozen=True)
class LoopTiming:
    """Physics step and control period, s; raises :class:`ParameterError` unless
    both are positive and finite and the period is a whole multiple of the step."""

    physics_step: float
    control_period: float

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return int(round(self.control_period / self.physics_step))

    def __post_init__(self) -> None:
        if not (self.physics_step > 0 and math.isfinite(self.physics_step)):
            raise ParameterError("physics_step", self.physics_step, "> 0 s")
        if not (self.control_period > 0 and math.isfinite(self.control_period)):
            raise ParameterError("control_period", self.control_period, "> 0 s")
        n = self.control_period / self.physics_step
        if n > MAX_SUBSTEPS:
            raise ParameterError("physics_step", self.physics_step,
                                 f">= control period / {MAX_SUBSTEPS:g} = "
                                 f"{self.control_period / MAX_SUBSTEPS:g} s",
                                 f"{n:.3g} physics steps per control period")
        if n < 1 - 1e-9 or abs(n - round(n)) > 1e-6 * n:
            raise ParameterError("control_period", self.control_period,
                                 f"a whole multiple of the physics step {self.physics_step:g} s",
                                 f"ratio {n:.6g} is not an integer")


def substeps_per_period(control_period: float, physics_step: float, *,
                        file: str | Path | None = None) -> int:
    """Physics steps per control period (both in s), checked as by :class:`LoopTiming`.

    Raises :class:`ParameterError` (naming ``file`` when given) unless both are
    positive and finite and ``control_period`` is a whole multiple of ``physics_step``.
    """
    try:
        return LoopTiming(physics_step, control_period).substeps
    except ParameterError as err:
        if file is None:
            raise
        raise err.with_context(file=file) from None
