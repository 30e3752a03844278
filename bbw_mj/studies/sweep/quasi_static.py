"""The ``quasi-static`` sweep model: a case's sizing metrics without a simulation.

:func:`quasi_static_profile` drives the feel (eq. 1 and the reference filter of
:mod:`bbw_mj.feel.reference`) with the scenario's force to get the desired pad
motion, then asks the quasi-static plant
(:func:`bbw_mj.physics.quasi_static.quasi_static_plant`) what that motion needs
from the hydraulics; :func:`quasi_static_metrics` reduces it to the closed-loop
metric names (milliseconds per case, for screening).  The desired pad motion
depends only on feel, scenario, duration and period, so a sweep's points share it.
"""

from __future__ import annotations

import json
import math

import numpy as np

from bbw_mj.feel.profile import FeelProfile, feel_profile_to_toml_table
from bbw_mj.feel.reference import ReferenceGenerator
from bbw_mj.params.scenarios import Scenario
from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.kinematics import LeverKinematics
from bbw_mj.physics.quasi_static import quasi_static_plant


def _pad_trajectory(feel: FeelProfile, scenario: Scenario, duration: float, period: float):
    """(t, F, s, ṡ, s̈): the desired pad motion of eq. (1) + the reference filter."""
    kin = LeverKinematics(0.05, 0.3, 0.0, 0.2, 0.05, 0.03, 0.3, 1e-6)   # unused piston part
    gen = ReferenceGenerator(feel, kin, period)
    gen.reset(0.0)
    n = int(math.floor(duration / period + 1e-9)) + 1
    t = np.arange(n) * period
    force = np.asarray(scenario.force(t), dtype=float)
    x = np.empty((n, 3))
    for k in range(n):
        x[k] = gen.step(float(force[k])).travel_f[:3]
    return t, force, x[:, 0], x[:, 1], x[:, 2]


#: Desired pad trajectories by (feel, scenario, duration, period): shared by a
#: sweep's points, which differ only in geometry.
_TRAJECTORIES: dict[str, tuple] = {}


def quasi_static_profile(testbed: Testbed, feel: FeelProfile, scenario: Scenario, *,
                         duration: float, control_period: float = 1e-4) -> dict[str, np.ndarray]:
    """What the desired motion needs from the hydraulics, sample by sample (SI arrays).

    The desired pad motion (eq. 1 driven by the scenario's force, the reference
    filter, sampled every ``control_period``) through
    :func:`bbw_mj.physics.quasi_static.quasi_static_plant` (its docstring has the
    equations).  Keys: time, force (driver, N), travel (pad, m), and the plant's
    s_k, v_k (piston, m, m/s), F_h (N), valve (required U, signed), p1, p2 (Pa),
    q1, q2 (m³/s into each chamber), reachable (bool).
    """
    key = json.dumps([feel_profile_to_toml_table(feel), scenario.to_table(), duration,
                      control_period], sort_keys=True)
    traj = _TRAJECTORIES.get(key)
    if traj is None:
        if len(_TRAJECTORIES) > 64:
            _TRAJECTORIES.clear()
        traj = _TRAJECTORIES[key] = _pad_trajectory(feel, scenario, duration, control_period)
    t, force, s, sd, sdd = traj
    return {"time": t, "force": force, "travel": s,
            **quasi_static_plant(testbed, force, s, sd, sdd)}


def quasi_static_metrics(testbed: Testbed, feel: FeelProfile, scenario: Scenario, *,
                         duration: float, control_period: float = 1e-4) -> dict[str, float]:
    """Sizing metrics of :func:`quasi_static_profile` under the closed-loop metric names.

    peak_valve_command is the *required* |U| (may exceed 1; ∞ where the valve
    cannot make the force), saturation_time_s the time it is >= 1; peak pressures
    are ∞ if any sample is unreachable; the tracking metrics are NaN.
    """
    q = quasi_static_profile(testbed, feel, scenario, duration=duration,
                             control_period=control_period)
    ok = bool(q["reachable"].all())
    nan = math.nan
    u = np.abs(q["valve"])
    return {
        "peak_piston_error_m": nan, "rms_piston_error_m": nan, "time_of_peak_error_s": nan,
        "peak_travel_error_m": nan, "rms_travel_error_m": nan,
        "peak_valve_command": float(u.max()),
        "saturation_time_s": float(np.count_nonzero(u >= 1.0 - 1e-9) * control_period),
        "p1_min_Pa": float(np.nanmin(q["p1"])) if ok else nan,
        "p1_max_Pa": float(np.nanmax(q["p1"])) if ok else math.inf,
        "p2_min_Pa": float(np.nanmin(q["p2"])) if ok else nan,
        "p2_max_Pa": float(np.nanmax(q["p2"])) if ok else math.inf,
        "peak_piston_force_N": float(np.max(np.abs(q["F_h"]))),
        "peak_flow_m3ps": float(max(np.abs(q["q1"]).max(), np.abs(q["q2"]).max())),
        "peak_piston_speed_mps": float(np.max(np.abs(q["v_k"]))),
        "stroke_min_m": float(q["s_k"].min()), "stroke_max_m": float(q["s_k"].max()),
        "peak_travel_m": float(q["travel"].max()), "peak_pad_force_N": float(q["force"].max()),
    }
