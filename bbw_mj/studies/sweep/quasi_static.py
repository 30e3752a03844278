"""Geometry sweeps: definition (TOML), cases, validation, resumable runner, results table.

A sweep varies dotted testbed fields (``geometry.r1``, ``cylinder.bore``, …)
over bounds, on a grid or a seeded Latin-hypercube sample, and runs every point
on every scenario.  Each *case* (one point on one scenario) is a pure function
of its inputs (:func:`evaluate_case`): the same case gives the same record,
bit for bit, in any process and on any executor.  The runner

1. validates every case first (field ranges, linkage over the travel, feel
   travel): an impossible geometry becomes an ``invalid`` record with the
   reason and is never simulated;
2. sends the valid cases to an executor (:mod:`bbw_mj.executors`) with
   ``submit``; a divergence or any other failure of a case becomes a
   ``diverged`` / ``error`` record and never stops the sweep;
3. writes each finished case atomically as ``cases/<hash>.json`` (write, fsync,
   rename), keyed by a SHA-256 of the case's complete inputs; a sweep started
   again skips every case whose record exists;
4. rebuilds the table from the records in case-id order (never in completion
   order): ``results.csv`` (and ``results.parquet`` with pyarrow), the ranking
   of the points, the metric maps and ranking plots, ``sweep.json`` (counts,
   timing) and ``sweep.toml`` (the definition, self-contained).

Two models evaluate a case: ``closed-loop`` (the MuJoCo simulation with the
controller, :func:`bbw_mj.sim.simulate`) and ``quasi-static`` (no simulation:
rigid-body inverse dynamics along the desired trajectory with incompressible
oil and the steady valve law, :func:`quasi_static_metrics`; milliseconds per
case, for screening).  The objective used for ranking and optimization is
:class:`Objective` (docs/geometry.md).
"""

from __future__ import annotations

import json
import math

import numpy as np

from bbw_mj.feel.profile import FeelProfile, feel_profile_to_toml_table
from bbw_mj.params.scenarios import Scenario
from bbw_mj.params.testbed import Testbed


# --------------------------------------------------------------------------------------
# Quasi-static model
# --------------------------------------------------------------------------------------
def _pad_trajectory(feel: FeelProfile, scenario: Scenario, duration: float, period: float):
    """(t, F, s, ṡ, s̈): the desired pad motion of eq. (1) + the reference filter."""
    from bbw_mj.feel.reference import ReferenceGenerator
    from bbw_mj.physics.kinematics import LeverKinematics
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


#: Piston speed below which the quasi-static valve counts as closed, m/s.
QS_DEADBAND_MPS = 1e-6


def _branch(v: np.ndarray, deadband: float) -> np.ndarray:
    """True where the valve is on its release branch (U > 0): sign of the last
    piston speed beyond ±deadband, forward-filled; False before any motion."""
    sign = np.where(v > deadband, 1, np.where(v < -deadband, -1, 0))
    idx = np.where(sign != 0, np.arange(len(v)), -1)
    last = np.maximum.accumulate(idx)
    filled = np.where(last >= 0, sign[np.maximum(last, 0)], -1)
    return filled > 0


def quasi_static_profile(testbed: Testbed, feel: FeelProfile, scenario: Scenario, *,
                         duration: float, control_period: float = 1e-4) -> dict[str, np.ndarray]:
    """What the desired motion needs from the hydraulics, sample by sample (SI arrays).

    Along the desired pad motion (eq. 1 driven by the scenario's force, the
    reference filter), mapped to the piston by the exact kinematics: the hydraulic
    force F_h = p1·A1 − p2·A2 = m·s̈ + ½·m'·ṡ² + F_f(ṡ) − F_k (rigid bodies,
    F_f = a_f·ṡ + b_f·tanh(ṡ/2 mm/s)).  With incompressible oil the chamber flows
    are Q1 = A1·ṡ, Q2 = −A2·ṡ, and the valve (turbulent lands, eq. 7) gives in
    closed form, on the release branch (U > 0) and the apply branch (U < 0):

        release: (k·U)² = (A1³ + A2³)·ṡ² / (A1·p_S − A2·p0 − F_h),
                 p1 = p_S − (A1·ṡ/kU)²,  p2 = p0 + (A2·ṡ/kU)²;
        apply:   (k·U)² = (A1³ + A2³)·ṡ² / (F_h − A1·p0 + A2·p_S),
                 p1 = p0 + (A1·ṡ/kU)²,   p2 = p_S − (A2·ṡ/kU)².

    A non-positive denominator means the valve cannot make the force: |U| = ∞ and
    the pressures are NaN ('reachable' False).  The branch is the sign of ṡ; while
    |ṡ| < 1 µm/s the valve is closed and the chambers keep the branch of the last
    motion; before any motion they hold the simulation's rest state
    (p2 = (p_S + p0)/2, p1 from the force balance, U = 0).

    Keys: time, force (driver, N), travel (pad, m), s_k, v_k (piston, m, m/s),
    F_h (N), valve (required U, signed), p1, p2 (Pa), q1, q2 (m³/s into each
    chamber), reachable (bool).
    """
    from bbw_mj.physics.kinematics import LeverKinematics
    key = json.dumps([feel_profile_to_toml_table(feel), scenario.to_table(), duration,
                      control_period], sort_keys=True)
    traj = _TRAJECTORIES.get(key)
    if traj is None:
        if len(_TRAJECTORIES) > 64:
            _TRAJECTORIES.clear()
        traj = _TRAJECTORIES[key] = _pad_trajectory(feel, scenario, duration, control_period)
    t, force, s, sd, sdd = traj
    g, cyl, fl, fr = testbed.geometry, testbed.cylinder, testbed.fluid, testbed.friction
    kin = LeverKinematics.from_testbed(testbed)
    phi, phid, phidd = s / g.r2, sd / g.r2, sdd / g.r2
    J, J1, _ = kin.jacobian_derivatives(phi)
    s_k = kin.piston_position(phi)
    v = J * phid
    a = J * phidd + J1 * phid ** 2
    m, m_s, _ = kin.effective_mass_derivatives(phi)
    F_k = force * g.r2 / J
    F_f = fr.viscous * v + fr.coulomb * np.tanh(v / 2e-3)
    F_h = m * a + 0.5 * m_s * v ** 2 + F_f - F_k
    A1, A2 = cyl.A1, cyl.A2
    pS, p0 = fl.p_supply, fl.p_tank
    k = testbed.valve.flow_coefficient
    cubes = A1 ** 3 + A2 ** 3
    release = _branch(v, QS_DEADBAND_MPS)
    den = np.where(release, A1 * pS - A2 * p0 - F_h, F_h - A1 * p0 + A2 * pS)
    reachable = den > 0.0
    safe = np.where(reachable, den, 1.0)
    u_abs = np.where(reachable, np.abs(v) * np.sqrt(cubes / safe) / k, np.inf)
    dp1, dp2 = A1 ** 2 * safe / cubes, A2 ** 2 * safe / cubes    # (A·ṡ/kU)²
    p1 = np.where(release, pS - dp1, p0 + dp1)
    p2 = np.where(release, p0 + dp2, pS - dp2)
    still = ~np.maximum.accumulate(np.abs(v) > QS_DEADBAND_MPS)   # before any motion
    p2_rest = 0.5 * (pS + p0)
    p1 = np.where(still, (p2_rest * A2 + F_h) / A1, p1)
    p2 = np.where(still, p2_rest, p2)
    u_abs = np.where(still, 0.0, u_abs)
    reachable = reachable | still
    p1 = np.where(reachable, np.maximum(p1, fl.p_vapour), np.nan)
    p2 = np.where(reachable, np.maximum(p2, fl.p_vapour), np.nan)
    return {"time": t, "force": force, "travel": s, "s_k": s_k, "v_k": v, "F_h": F_h,
            "valve": np.where(release, u_abs, -u_abs), "p1": p1, "p2": p2,
            "q1": A1 * v, "q2": -A2 * v, "reachable": reachable}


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
