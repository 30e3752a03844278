"""Display units of SI quantities by name suffix or testbed field (Pa → bar, m → mm)."""

from __future__ import annotations

import math

from bbw_mj.params.testbed import testbed_float_fields

#: Display scaling of SI suffixes: (suffix, factor, unit).
_DISPLAY = (("_Pa", 1e-5, "bar"), ("_m", 1e3, "mm"), ("_s", 1e3, "ms"), ("_N", 1.0, "N"),
            ("_m3ps", 6e4, "L/min"), ("_mps", 1e3, "mm/s"), ("_m2", 1e6, "mm²"))


def display_scale(name: str) -> tuple[float, str]:
    """(factor, unit) to show an SI column in readable units, e.g. Pa → bar."""
    for suffix, factor, unit in _DISPLAY:
        if name.endswith(suffix):
            return factor, unit
    if name.startswith(("geometry.", "cylinder.")):
        unit = testbed_float_fields().get(name, "")
        if unit == "m":
            return 1e3, "mm"
        if unit == "rad":
            return 180.0 / math.pi, "deg"
    return 1.0, ""


def display_label(name: str) -> str:
    """An axis label with the display unit, e.g. 'p1_max_Pa [bar]'."""
    _, unit = display_scale(name)
    return f"{name} [{unit}]" if unit else name
