"""The objective J of a sweep case and of a point, for ranking and optimization.

:class:`Objective` weighs a case's metrics (peak tracking error, peak chamber
pressure, saturated time, peak valve command) and its linkage figures (pedal
ratio at rest and at full travel against targets) into one dimensionless J,
lower is better (docs/geometry.md).  Its weights are the ``[objective]`` table
of a sweep file; the sweep's ranking and :mod:`bbw_mj.studies.optimize` both
read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bbw_mj.params.fields import check_fields, quantity


@dataclass(frozen=True)
class Objective:
    """Weighted objective of a case, dimensionless (lower is better; docs/geometry.md).

    J = error_weight·e/error_scale + pressure_weight·p/p_S + saturation_weight·t_sat/T
    + valve_weight·|U| + ratio_weight·½·[(ρ0/ρ0* − 1)² + (ρ1/ρ1* − 1)²]

    with e the peak piston tracking error (m; left out where the model has none:
    quasi-static), p the peak chamber pressure (Pa), p_S the supply pressure, t_sat
    the time the valve command saturates (s), T the case's duration (s), |U| the
    peak valve command (the required one in quasi-static: may exceed 1), and ρ0, ρ1
    the pedal ratio at rest and at full travel against the targets ρ0*, ρ1*.  A
    failed case, or a non-finite J, scores ``penalty``.  A point's J is the mean of
    its scenarios' (``penalty`` if any of them failed).
    """

    error_weight: float = quantity("1", "weight of the peak tracking error", ge=0.0, le=1e6,
                                   default=1.0)
    error_scale: float = quantity("m", "tracking error worth one unit of J", gt=0.0, le=1.0,
                                  default=1e-4)
    pressure_weight: float = quantity("1", "weight of peak chamber pressure / p_supply",
                                      ge=0.0, le=1e6, default=1.0)
    saturation_weight: float = quantity("1", "weight of saturated time / duration",
                                        ge=0.0, le=1e6, default=1.0)
    valve_weight: float = quantity("1", "weight of the peak |valve command|", ge=0.0, le=1e6,
                                   default=0.0)
    ratio_weight: float = quantity("1", "weight of the pedal-ratio deviation from the targets",
                                   ge=0.0, le=1e6, default=0.0)
    ratio_rest: float = quantity("1", "target pedal ratio at rest ρ0*", gt=0.0, le=100.0,
                                 default=4.0)
    ratio_full: float = quantity("1", "target pedal ratio at full travel ρ1*", gt=0.0,
                                 le=100.0, default=5.0)
    penalty: float = quantity("1", "J of an invalid or failed case (above any feasible J)",
                              gt=0.0, le=1e12, default=1e3)

    def __post_init__(self) -> None:
        check_fields(self)

    def terms(self, metrics: dict, figures: dict, p_supply_Pa: float,
              duration_s: float) -> dict[str, float]:
        """The weighted terms of J for one case (metrics and linkage figures)."""
        e = metrics.get("peak_piston_error_m", math.nan)
        p = max(metrics.get("p1_max_Pa", math.nan), metrics.get("p2_max_Pa", math.nan))
        out = {
            "error": 0.0 if math.isnan(e) else self.error_weight * e / self.error_scale,
            "pressure": self.pressure_weight * p / p_supply_Pa,
            "saturation": self.saturation_weight * metrics.get("saturation_time_s", math.nan)
            / duration_s,
            "valve": self.valve_weight * metrics.get("peak_valve_command", math.nan)
            if self.valve_weight else 0.0,
            "ratio": 0.0,
        }
        if self.ratio_weight:
            r0 = figures.get("pedal_ratio_rest", math.nan) / self.ratio_rest - 1.0
            r1 = figures.get("pedal_ratio_full", math.nan) / self.ratio_full - 1.0
            out["ratio"] = self.ratio_weight * 0.5 * (r0 * r0 + r1 * r1)
        return out

    def case_value(self, status: str, metrics: dict, figures: dict, p_supply_Pa: float,
                   duration_s: float) -> float:
        """J of one case (``penalty`` unless status is 'ok' and J is finite)."""
        if status != "ok":
            return self.penalty
        j = math.fsum(self.terms(metrics, figures, p_supply_Pa, duration_s).values())
        return j if math.isfinite(j) else self.penalty

    def point_value(self, case_values) -> float:
        """J of a point: the mean over its scenarios, or ``penalty`` if one failed."""
        vals = list(case_values)
        if not vals or any(v >= self.penalty for v in vals):
            return self.penalty
        return math.fsum(vals) / len(vals)
