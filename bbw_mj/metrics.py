"""Figures of merit of a closed-loop run (SI units in every key's suffix)."""

from __future__ import annotations

import numpy as np

#: Threshold on |U_unsaturated| counted as saturation.
SATURATION = 1.0 - 1e-9


def feel_force_residual(result, profile, min_speed: float = 1e-3) -> np.ndarray:
    """Eq. (1) residual of the *rendered* motion, N: F_p − [f(s) ± F_c(s) + d(s)·ṡ].

    s is the true pad travel, ṡ its rate, F_p the measured pad force; evaluated
    only where the pad moves faster than ``min_speed`` (m/s) (sticking admits
    any force inside the band); NaN elsewhere.
    """
    s = result["pedal_travel"]
    t = result["time"]
    v = np.gradient(s, t)
    force = result["pad_force_measured"]
    out = np.full_like(s, np.nan)
    for sign, feel_set in ((1.0, profile.apply), (-1.0, profile.release)):
        sel = sign * v > min_speed
        if not np.any(sel):
            continue
        ss, vv = np.clip(s[sel], 0.0, profile.s_max), v[sel]
        law = (feel_set.spring_force(ss) + sign * feel_set.coulomb_force(ss)
               + feel_set.damping(ss) * vv)
        out[sel] = force[sel] - law
    return out


def compute_metrics(result, profile=None) -> dict[str, float]:
    """Tracking, feel, valve, pressure and simulation figures of one run."""
    ch = result.channels
    e = ch["tracking_error"]
    period = result.timing.control_period
    u_raw = ch["valve_command_unsaturated"]
    travel_err = ch["pedal_travel"] - ch["travel_feel"]
    m = {
        "peak_piston_error_m": float(np.max(np.abs(e))),
        "rms_piston_error_m": float(np.sqrt(np.mean(e ** 2))),
        "time_of_peak_error_s": float(ch["time"][int(np.argmax(np.abs(e)))]),
        "peak_travel_error_m": float(np.max(np.abs(travel_err))),
        "rms_travel_error_m": float(np.sqrt(np.mean(travel_err ** 2))),
        "peak_valve_command": float(np.max(np.abs(ch["valve_command"]))),
        "saturation_time_s": float(np.count_nonzero(np.abs(u_raw) >= SATURATION) * period),
        "p1_min_Pa": float(ch["p1"].min()), "p1_max_Pa": float(ch["p1"].max()),
        "p2_min_Pa": float(ch["p2"].min()), "p2_max_Pa": float(ch["p2"].max()),
        "peak_piston_force_N": float(np.max(np.abs(ch["piston_force"]))),
        "peak_flow_m3ps": float(max(np.abs(ch["flow_1"]).max(), np.abs(ch["flow_2"]).max())),
        "peak_piston_speed_mps": float(np.max(np.abs(ch["piston_velocity"]))),
        "stroke_min_m": float(ch["piston_position"].min()),
        "stroke_max_m": float(ch["piston_position"].max()),
        "peak_travel_m": float(ch["pedal_travel"].max()),
        "peak_pad_force_N": float(ch["pad_force"].max()),
        "max_loop_gap_m": float(ch["loop_gap"].max()),
        "cavitation_steps": float(result.cavitation_steps),
        "mujoco_warnings": float(sum(result.warnings.values())),
    }
    if profile is not None:
        r = feel_force_residual(result, profile)
        moving = r[np.isfinite(r)]
        m["feel_force_residual_rms_N"] = float(np.sqrt(np.mean(moving ** 2))) if moving.size else 0.0
        m["feel_force_residual_peak_N"] = float(np.max(np.abs(moving))) if moving.size else 0.0
    return m
