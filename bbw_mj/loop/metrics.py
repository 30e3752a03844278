"""Figures of merit of a closed-loop run (SI units in every key's suffix).

Computed online by :class:`MetricsSink` (a sink of :func:`bbw_mj.loop.simulate.simulate`,
constant memory), so a long run needs no arrays; :func:`compute_metrics` and
:func:`metrics_from_channels` feed a finished result's or a log's arrays through
the same code; :func:`feel_force_residual` is eq. (1)'s residual per sample.
"""

from __future__ import annotations

import math

import numpy as np

#: Threshold on |U_unsaturated| counted as saturation.
SATURATION = 1.0 - 1e-9
#: Pad speed above which eq. (1)'s residual is evaluated (sticking admits any force), m/s.
MIN_FEEL_SPEED = 1e-3


class MetricsSink:
    """Accumulates the metrics sample by sample (a :class:`bbw_mj.loop.simulate.Sink`)."""

    def __init__(self, profile=None):
        self.profile = profile
        self.n = 0
        self.acc = {"peak_e": 0.0, "t_peak": 0.0, "sum_e2": 0.0, "peak_te": 0.0, "sum_te2": 0.0,
                    "peak_u": 0.0, "n_sat": 0, "p1_min": math.inf, "p1_max": -math.inf,
                    "p2_min": math.inf, "p2_max": -math.inf, "peak_f": 0.0, "peak_q": 0.0,
                    "peak_v": 0.0, "s_min": math.inf, "s_max": -math.inf, "travel_max": -math.inf,
                    "pad_max": -math.inf, "gap_max": 0.0, "res_n": 0, "res_sum2": 0.0,
                    "res_peak": 0.0}
        self.period = None
        self._hist = []   # last two (t, travel, force) for the central-difference speed

    def start(self, info: dict) -> None:
        self.period = info["control_period"]

    def sample(self, index: int, v: dict, terms: dict | None = None) -> None:
        a = self.acc
        e = v["tracking_error"]
        if abs(e) > a["peak_e"]:
            a["peak_e"], a["t_peak"] = abs(e), v["time"]
        a["sum_e2"] += e * e
        te = v["pedal_travel"] - v["travel_feel"]
        a["peak_te"] = max(a["peak_te"], abs(te))
        a["sum_te2"] += te * te
        a["peak_u"] = max(a["peak_u"], abs(v["valve_command"]))
        a["n_sat"] += abs(v["valve_command_unsaturated"]) >= SATURATION
        a["p1_min"], a["p1_max"] = min(a["p1_min"], v["p1"]), max(a["p1_max"], v["p1"])
        a["p2_min"], a["p2_max"] = min(a["p2_min"], v["p2"]), max(a["p2_max"], v["p2"])
        a["peak_f"] = max(a["peak_f"], abs(v["piston_force"]))
        a["peak_q"] = max(a["peak_q"], abs(v["flow_1"]), abs(v["flow_2"]))
        a["peak_v"] = max(a["peak_v"], abs(v["piston_velocity"]))
        s = v["piston_position"]
        a["s_min"], a["s_max"] = min(a["s_min"], s), max(a["s_max"], s)
        a["travel_max"] = max(a["travel_max"], v["pedal_travel"])
        a["pad_max"] = max(a["pad_max"], v["pad_force"])
        a["gap_max"] = max(a["gap_max"], v["loop_gap"])
        self.n += 1
        if self.profile is not None:
            h = self._hist
            h.append((v["time"], v["pedal_travel"], v["pad_force_measured"]))
            if len(h) == 2:      # first sample: one-sided difference (as numpy.gradient)
                self._residual(h[0], (h[1][1] - h[0][1]) / (h[1][0] - h[0][0]))
            elif len(h) == 3:    # interior: central difference at the middle sample
                self._residual(h[1], (h[2][1] - h[0][1]) / (h[2][0] - h[0][0]))
                h.pop(0)

    def _residual(self, row, speed) -> None:
        _, s, force = row
        prof = self.profile
        if speed > MIN_FEEL_SPEED:
            st, sign = prof.apply, 1.0
        elif speed < -MIN_FEEL_SPEED:
            st, sign = prof.release, -1.0
        else:
            return
        s = min(max(s, 0.0), prof.s_max)
        law = float(st.spring_force(s) + sign * st.coulomb_force(s) + st.damping(s) * speed)
        r = force - law
        a = self.acc
        a["res_n"] += 1
        a["res_sum2"] += r * r
        a["res_peak"] = max(a["res_peak"], abs(r))

    def finish(self, status: str, message: str = "") -> None:
        h = self._hist
        if self.profile is not None and len(h) == 2:   # last sample: one-sided difference
            self._residual(h[1], (h[1][1] - h[0][1]) / (h[1][0] - h[0][0]))
            h.pop(0)

    def metrics(self, warnings: dict | None = None, cavitation_steps: int = 0) -> dict[str, float]:
        a, n = self.acc, max(self.n, 1)
        m = {
            "peak_piston_error_m": a["peak_e"], "rms_piston_error_m": math.sqrt(a["sum_e2"] / n),
            "time_of_peak_error_s": a["t_peak"],
            "peak_travel_error_m": a["peak_te"], "rms_travel_error_m": math.sqrt(a["sum_te2"] / n),
            "peak_valve_command": a["peak_u"],
            "saturation_time_s": a["n_sat"] * (self.period or 0.0),
            "p1_min_Pa": a["p1_min"], "p1_max_Pa": a["p1_max"],
            "p2_min_Pa": a["p2_min"], "p2_max_Pa": a["p2_max"],
            "peak_piston_force_N": a["peak_f"], "peak_flow_m3ps": a["peak_q"],
            "peak_piston_speed_mps": a["peak_v"],
            "stroke_min_m": a["s_min"], "stroke_max_m": a["s_max"],
            "peak_travel_m": a["travel_max"], "peak_pad_force_N": a["pad_max"],
            "max_loop_gap_m": a["gap_max"],
            "cavitation_steps": float(cavitation_steps),
            "mujoco_warnings": float(sum((warnings or {}).values())),
        }
        if self.profile is not None:
            k = a["res_n"]
            m["feel_force_residual_rms_N"] = math.sqrt(a["res_sum2"] / k) if k else 0.0
            m["feel_force_residual_peak_N"] = a["res_peak"]
        return {key: float(val) for key, val in m.items()}


def compute_metrics(result, profile=None) -> dict[str, float]:
    """The metrics of a finished run's arrays (same code as the online sink)."""
    if result.metrics is not None and (profile is None) == (result.metrics_profile is None):
        return dict(result.metrics)
    return metrics_from_channels(result.channels, result.timing.control_period, profile,
                                 result.warnings, result.cavitation_steps)


def metrics_from_channels(ch, control_period: float, profile=None, warnings=None,
                          cavitation_steps: int = 0) -> dict[str, float]:
    """The metrics of channel arrays (a result or a log read back), through the online sink."""
    sink = MetricsSink(profile)
    sink.start({"control_period": control_period})
    names = list(ch)
    for k in range(len(ch["time"])):
        sink.sample(k, {name: float(ch[name][k]) for name in names})
    sink.finish("ok")
    return sink.metrics(warnings, cavitation_steps)


def feel_force_residual(result, profile, min_speed: float = MIN_FEEL_SPEED) -> np.ndarray:
    """Eq. (1) residual of the *rendered* motion, N: F_p − [f(s) ± F_c(s) + d(s)·ṡ], per sample.

    s is the true pad travel, ṡ its rate (central differences), F_p the
    measured pad force; NaN where the pad moves slower than ``min_speed`` m/s.
    """
    s, t = result["pedal_travel"], result["time"]
    v = np.gradient(s, t)
    out = np.full_like(s, np.nan)
    for sign, st in ((1.0, profile.apply), (-1.0, profile.release)):
        sel = sign * v > min_speed
        if np.any(sel):
            ss = np.clip(s[sel], 0.0, profile.s_max)
            out[sel] = result["pad_force_measured"][sel] - (
                st.spring_force(ss) + sign * st.coulomb_force(ss) + st.damping(ss) * v[sel])
    return out
