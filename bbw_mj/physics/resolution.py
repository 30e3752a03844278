"""Does a physics step (and a control rate) resolve a testbed's hydraulic mode?

The oil column is a spring K_h = A1²E/V1 + A2²E/V2 against the moving mass m(φ)
of the linkage (:func:`bbw_mj.physics.hydraulics.hydraulic_frequency`,
:meth:`bbw_mj.physics.kinematics.LeverKinematics.effective_mass`); its natural
frequency f_h = ω_h/2π varies over the travel.  :func:`hydraulic_mode` takes
its range over φ ∈ [0, φ_max] at the supply pressure p_S in both chambers (the
stiffest oil the valve feeds: E(p) grows with p when air is entrained; with
the paper's constant E the pressure does not enter).

:func:`resolution_problems` applies the criterion of docs/numerics.md ("The
guard"): at least :data:`MIN_STEPS_PER_PERIOD` physics steps per period of the
fastest mode, and at least :data:`MIN_SAMPLES_PER_PERIOD` control samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.hydraulics import hydraulic_frequency
from bbw_mj.physics.kinematics import LeverKinematics

#: Physics steps per period of the fastest hydraulic mode below which the step-halving
#: criterion of docs/numerics.md failed (132 steps failed, 187 and more passed).
MIN_STEPS_PER_PERIOD = 150
#: Control samples per period of the fastest hydraulic mode below which the loop
#: controls a mode within a factor 5 of its Nyquist frequency.
MIN_SAMPLES_PER_PERIOD = 10
#: Candidate physics steps, s, largest first (1, 1.25, 2, 2.5, 4, 5 per decade).
_NICE = sorted((float(f"{m}e{e}") for e in range(-9, -3) for m in (1, 1.25, 2, 2.5, 4, 5)),
               reverse=True)


@dataclass(frozen=True)
class HydraulicMode:
    """Range of the oil column's natural frequency over the travel."""

    f_min: float      #: Hz
    f_max: float      #: Hz
    phi_at_max: float  #: rad, pedal angle of f_max

    @property
    def period_min(self) -> float:
        """Shortest period 1/f_max, s."""
        return 1.0 / self.f_max


def hydraulic_mode(testbed: Testbed, samples: int = 201) -> HydraulicMode:
    """f_h = ω_h/2π over ``samples`` pedal angles in [0, φ_max] (p1 = p2 = p_S)."""
    kin = LeverKinematics.from_testbed(testbed)
    phi = np.linspace(0.0, testbed.geometry.phi_max, samples)
    p = testbed.fluid.p_supply
    f = hydraulic_frequency(kin.piston_position(phi), p, p, kin.effective_mass(phi),
                            testbed.cylinder, testbed.fluid) / (2.0 * math.pi)
    i = int(np.argmax(f))
    return HydraulicMode(float(f.min()), float(f[i]), float(phi[i]))


def dividing_step(limit: float, control_period: float) -> float:
    """The largest physics step <= ``limit`` s that divides ``control_period`` s: a round
    value (1, 1.25, 2, 2.5, 4, 5 × 10^k) if one does, else control_period/n."""
    for dt in _NICE:
        n = control_period / dt
        if dt <= limit * (1 + 1e-12) and abs(n - round(n)) <= 1e-9 * n:
            return dt
    return control_period / math.ceil(control_period / limit * (1 - 1e-12))


def resolving_step(mode: HydraulicMode, control_period: float) -> float:
    """The largest physics step, s, dividing ``control_period`` s with at least
    MIN_STEPS_PER_PERIOD steps per period of ``mode``'s fastest frequency."""
    return dividing_step(mode.period_min / MIN_STEPS_PER_PERIOD, control_period)


@dataclass(frozen=True)
class Problem:
    """One criterion a run misses (SI)."""

    kind: str          #: the run setting at fault: 'physics_step' (s) or 'control_rate' (Hz)
    value: float       #: its value, s or Hz
    allowed: str       #: the range that meets the criterion
    message: str       #: what is missed, one sentence
    suggestion: str    #: a command-line option that meets it


def resolution_problems(testbed: Testbed, physics_step: float,
                        control_period: float) -> tuple[HydraulicMode, list[Problem]]:
    """The hydraulic mode of ``testbed`` and the criteria it misses at ``physics_step`` s
    and ``control_period`` s (none: the step and the rate resolve it)."""
    mode = hydraulic_mode(testbed)
    problems = []
    where = (f"the hydraulic mode of testbed '{testbed.name}' reaches {mode.f_max:.4g} Hz "
             f"(E = {testbed.fluid.bulk_modulus:.3g} Pa, φ = {mode.phi_at_max:.3g} rad)")
    samples = mode.period_min / control_period
    # the control period the suggestions assume: a faster one if the rate falls short
    period = control_period if samples >= MIN_SAMPLES_PER_PERIOD else next(
        t for t in _NICE if t <= mode.period_min / MIN_SAMPLES_PER_PERIOD)
    steps = mode.period_min / physics_step
    if steps < MIN_STEPS_PER_PERIOD:
        problems.append(Problem(
            "physics_step", physics_step,
            f"<= {mode.period_min / MIN_STEPS_PER_PERIOD:.3g} s, {MIN_STEPS_PER_PERIOD} steps "
            f"per period of {mode.f_max:.4g} Hz",
            f"{where}: the physics step {physics_step:g} s takes {steps:.1f} steps per "
            f"period, fewer than {MIN_STEPS_PER_PERIOD} (docs/numerics.md)",
            f"--physics-step {resolving_step(mode, period):g}"))
    if samples < MIN_SAMPLES_PER_PERIOD:
        problems.append(Problem(
            "control_rate", 1.0 / control_period,
            f">= {MIN_SAMPLES_PER_PERIOD * mode.f_max:.4g} Hz, {MIN_SAMPLES_PER_PERIOD} "
            f"samples per period of {mode.f_max:.4g} Hz",
            f"{where}: the control rate {1 / control_period:g} Hz samples it "
            f"{samples:.1f} times per period, fewer than {MIN_SAMPLES_PER_PERIOD} "
            f"(Nyquist {0.5 / control_period:g} Hz)",
            f"--control-rate {1 / period:g}" + (
                "" if steps < MIN_STEPS_PER_PERIOD or dividing_step(physics_step, period)
                == physics_step else f" --physics-step {dividing_step(physics_step, period):g}")))
    return mode, problems
