"""Typed signals between the blocks of the loop (SI units)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True, slots=True)
class Measurement:
    """What the rig's real-time computer samples at one control instant."""

    time: float          #: s
    pedal_angle: float   #: rad, potentiometer
    p1: float            #: Pa, cap-side chamber pressure sensor
    p2: float            #: Pa, rod-side chamber pressure sensor
    pad_force: float     #: N, strain gauge (push perpendicular to the lever)


@dataclass(frozen=True, slots=True)
class Reference:
    """Desired motion at one control instant: pad travel and piston coordinates."""

    travel: float            #: m, feel solution s of eq. (1) (unfiltered)
    travel_velocity: float   #: m/s, its ṡ
    travel_f: tuple          #: (s, ṡ, s̈, s⃛) after the state-variable filter, m/sⁱ
    piston: tuple            #: (s_kd, ṡ_kd, s̈_kd, s⃛_kd), m/sⁱ
    phase: str               #: 'apply' | 'release' | 'stick'


@dataclass(frozen=True, slots=True)
class Command:
    """Controller output: the valve command, held until the next sample."""

    valve: float                 #: 1, normalized command U in [−1, 1] after saturation
    valve_unsaturated: float     #: 1, before saturation
    terms: dict = field(default_factory=dict)  #: named internals for logs (SI)
