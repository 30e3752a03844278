"""The trajectory generation module (Fig. 4): feel law → filtered derivatives → piston.

Per control sample: the measured pad force drives the pedal-feel solver of
eq. (1) (travel s), a state-variable filter delivers consistent (s, ṡ, s̈, s⃛),
and the exact kinematics map them to the piston coordinate (s_kd and its
derivatives) with φ = s/r2.
"""

from __future__ import annotations

from bbw_mj.feel.solver import PedalFeel
from bbw_mj.physics.filters import StateVariableFilter
from bbw_mj.physics.kinematics import LeverKinematics
from bbw_mj.signals import Reference


class ReferenceGenerator:
    """Measured pad force (N) in, :class:`Reference` out, once per control period."""

    def __init__(self, profile, kinematics: LeverKinematics, dt_s: float, *,
                 filter_order: int = 4, filter_bandwidth_hz: float = 100.0,
                 filter_kind: str = "critical"):
        if filter_order < 4:
            raise ValueError("the reference needs jerk: filter_order >= 4")
        self.feel = PedalFeel(profile)
        # First-order hold: the feel solution is sampled, not held, and with a
        # held (ZOH) input the top state (jerk) would carry the staircase.
        self.svf = StateVariableFilter(filter_order, filter_bandwidth_hz, dt_s, kind=filter_kind,
                                       hold="foh")
        self.kin = kinematics
        self.dt = dt_s
        self.inv_r2 = 1.0 / kinematics.r2

    def reset(self, travel_m: float = 0.0) -> None:
        self.feel.reset(travel_m)
        self.svf.reset(travel_m)

    def step(self, pad_force_N: float) -> Reference:
        s, sd = self.feel.step(pad_force_N, self.dt)
        x = self.svf.step(s)
        k = self.inv_r2
        piston = self.kin.piston_derivatives(x[0] * k, x[1] * k, x[2] * k, x[3] * k)
        return Reference(s, sd, (float(x[0]), float(x[1]), float(x[2]), float(x[3])),
                         tuple(float(p) for p in piston), self.feel.phase)
