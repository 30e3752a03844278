"""Test helpers: close the loop with MuJoCo's own forward kinematics."""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.optimize import least_squares

from bbw_mj.rig.accessor import RigIndex


def close_loop(model, data, idx: RigIndex, phi: float, guess=(0.0, None)) -> tuple[float, float]:
    """(θ, s_k) making rod_end coincide with rod_eye for pedal angle φ, by MuJoCo kinematics."""
    theta0, s0 = guess
    if s0 is None:
        s0 = float(model.key_qpos[idx.rest_key][idx.piston_qpos])

    def residual(x):
        data.qpos[idx.pedal_qpos] = phi
        data.qpos[idx.cylinder_qpos] = x[0]
        data.qpos[idx.piston_qpos] = x[1]
        mujoco.mj_kinematics(model, data)
        r = data.site_xpos[idx.rod_eye_site] - data.site_xpos[idx.rod_end_site]
        return r[[0, 2]]

    sol = least_squares(residual, [theta0, s0], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    residual(sol.x)
    return float(sol.x[0]), float(sol.x[1])


def random_geometries(n: int, seed: int):
    """n valid random testbeds around the reference (invalid draws are skipped)."""
    from bbw_mj.errors import ParameterError
    from bbw_mj.params.testbed import load_testbed

    base = load_testbed("reference")
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        changes = {
            "geometry.r1": rng.uniform(0.04, 0.11),
            "geometry.r2": rng.uniform(0.22, 0.34),
            "geometry.alpha": rng.uniform(-0.5, 0.8),
            "geometry.l_c0": rng.uniform(0.15, 0.35),
            "geometry.s_k0": rng.uniform(0.03, 0.07),
            "cylinder.stroke": rng.uniform(0.05, 0.08),
            "inertia.I_pedal": rng.uniform(0.01, 0.06),
            "inertia.m_piston": rng.uniform(0.2, 0.6),
        }
        try:
            out.append(base.replace(**changes))
        except ParameterError:
            continue
    return out
