"""The controller protocol: measurements and a reference in, a valve command out.

A controller never sees MuJoCo data.  The loop calls ``reset`` once with the
first sample, then ``update`` exactly once per control period; the returned
command is held (zero-order hold) until the next sample.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from bbw_mj.jit import jit
from bbw_mj.signals import Command, Measurement, Reference


@runtime_checkable
class Controller(Protocol):
    """What the simulation loop needs from a controller."""

    name: str      #: the registry name (controllers.registry), logged with every run
    period: float  #: s, the control period it was designed for
    model: object  #: its own Testbed (the reference generator maps with it), or None
    config: object  #: its configuration dataclass (logged as params), or None

    def reset(self, measurement: Measurement, reference: Reference) -> None:
        """Initialize internal states from the first sample."""

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        """One control step; the command is held until the next call."""


def saturate(u: float, limit: float = 1.0) -> float:
    """Clip the valve command to [−limit, limit]."""
    return limit if u > limit else (-limit if u < -limit else u)


#: :func:`saturate` compiled (:mod:`bbw_mj.jit`): the same source, for the compiled
#: controller blocks (Python code calls :func:`saturate`, which is faster there).
saturate_compiled = jit(saturate)
