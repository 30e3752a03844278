"""Figures of merit of a closed-loop run (SI units in every key's suffix).

Computed online by :class:`MetricsSink` (a sink of :func:`bbw_mj.loop.simulate.simulate`,
constant memory), so a long run needs no arrays; :func:`compute_metrics` and
:func:`metrics_from_channels` feed a finished result's or a log's arrays through
the same code; :func:`feel_force_residual` is eq. (1)'s residual per sample.

The per-sample accumulators are compiled (:mod:`bbw_mj.jit`) on one state record
per run (:data:`METRICS_STATE`, :func:`metrics_state`): :func:`metrics_sample`
(peaks, ranges, sums of squares in sample order, saturation count) and, for
eq. (1)'s residual, :func:`feel_sample` / :func:`feel_finish` (the pad speed by
differences over a two-sample history, the point due) and :func:`feel_residual`.
:class:`MetricsSink` evaluates the law at a due point with the profile's numpy
functions (the numbers it always gave); a compiled driver calls
:func:`metrics_feel_sample`, whose law is the solver's compiled kernel
(:func:`feel_law`, within ~1e-15 relative of the numpy one).
"""

from __future__ import annotations

import math

import numpy as np

from bbw_mj.feel.solver import FEEL_APPLY, FEEL_RELEASE, feel_kernel, pedal_feel_params
from bbw_mj.jit import jit

#: Threshold on |U_unsaturated| counted as saturation.
SATURATION = 1.0 - 1e-9
#: Pad speed above which eq. (1)'s residual is evaluated (sticking admits any force), m/s.
MIN_FEEL_SPEED = 1e-3
#: The channels a sample of the metrics reads.
SAMPLE_CHANNELS = ("time", "tracking_error", "pedal_travel", "travel_feel", "valve_command",
                   "valve_command_unsaturated", "p1", "p2", "piston_force", "flow_1", "flow_2",
                   "piston_velocity", "piston_position", "pad_force", "loop_gap",
                   "pad_force_measured")


#: The online metrics' state (one record per run, :func:`metrics_state`; SI): samples
#: seen; max |tracking error| m and the time of its first occurrence s; Σ e² m² in
#: sample order; max |pad travel − feel travel| m and Σ of its square; max |U|;
#: samples with |U_unsaturated| >= SATURATION; the pressures' ranges Pa; max |piston
#: force| N, max |q1|, |q2| m³/s, max |piston speed| m/s; the piston's stroke range m;
#: max pad travel m, max pad force N, max loop-closure gap m; eq. (1)'s residual:
#: samples evaluated, Σ residual² N² in sample order, max |residual| N; the residual's
#: history: samples held (0, 1 or 2), the older (h0) and newer (h1) sample's time s,
#: pad travel m and measured pad force N.
METRICS_STATE = np.dtype([(name, np.float64) for name in (
    "samples", "peak_error", "time_of_peak_error", "sum_error2", "peak_travel_error",
    "sum_travel_error2", "peak_valve", "saturated_samples", "p1_min", "p1_max", "p2_min",
    "p2_max", "peak_force", "peak_flow", "peak_speed", "stroke_min", "stroke_max",
    "travel_max", "pad_force_max", "gap_max", "residual_samples", "residual_sum2",
    "residual_peak", "history_samples", "h0_time", "h0_travel", "h0_force", "h1_time",
    "h1_travel", "h1_force")])
#: The residual's params (one record, :func:`metrics_params`): s_max of the feel
#: profile, m (travel clipped to [0, s_max]).
METRICS_PARAMS = np.dtype([("travel_limit", np.float64)])


def metrics_state() -> np.ndarray:
    """A fresh state of the online metrics (a 1-record array of :data:`METRICS_STATE`)."""
    a = np.zeros(1, METRICS_STATE)
    for name in ("p1_min", "p2_min", "stroke_min"):
        a[name] = math.inf
    for name in ("p1_max", "p2_max", "stroke_max", "travel_max", "pad_force_max"):
        a[name] = -math.inf
    return a


def metrics_params(profile) -> np.ndarray:
    """The read-only params of :func:`feel_sample` for a feel profile (or None): a 1-record
    array of :data:`METRICS_PARAMS`."""
    p = np.zeros(1, METRICS_PARAMS)
    p["travel_limit"] = float(profile.s_max) if profile is not None else 0.0
    p.flags.writeable = False
    return p


@jit
def metrics_sample(state, time, tracking_error, pedal_travel, travel_feel, valve_command,
                   valve_command_unsaturated, p1, p2, piston_force, flow_1, flow_2,
                   piston_velocity, piston_position, pad_force, loop_gap):
    """Add one sample (the channels of the same names, SI) to the metrics ``state``.

    Peaks and ranges are Python's ``max``/``min`` (a NaN never replaces a value),
    the sums of squares accumulate in sample order.
    """
    a = state[0]
    e = tracking_error
    ae = abs(e)
    if ae > a.peak_error:
        a.peak_error = ae
        a.time_of_peak_error = time
    a.sum_error2 += e * e
    te = pedal_travel - travel_feel
    x = abs(te)
    if x > a.peak_travel_error:
        a.peak_travel_error = x
    a.sum_travel_error2 += te * te
    x = abs(valve_command)
    if x > a.peak_valve:
        a.peak_valve = x
    if abs(valve_command_unsaturated) >= SATURATION:
        a.saturated_samples += 1.0
    if p1 < a.p1_min:
        a.p1_min = p1
    if p1 > a.p1_max:
        a.p1_max = p1
    if p2 < a.p2_min:
        a.p2_min = p2
    if p2 > a.p2_max:
        a.p2_max = p2
    x = abs(piston_force)
    if x > a.peak_force:
        a.peak_force = x
    x = abs(flow_1)
    if x > a.peak_flow:
        a.peak_flow = x
    x = abs(flow_2)
    if x > a.peak_flow:
        a.peak_flow = x
    x = abs(piston_velocity)
    if x > a.peak_speed:
        a.peak_speed = x
    s = piston_position
    if s < a.stroke_min:
        a.stroke_min = s
    if s > a.stroke_max:
        a.stroke_max = s
    if pedal_travel > a.travel_max:
        a.travel_max = pedal_travel
    if pad_force > a.pad_force_max:
        a.pad_force_max = pad_force
    if loop_gap > a.gap_max:
        a.gap_max = loop_gap
    a.samples += 1.0


@jit
def _residual_point(params, s, force, speed):
    """(sign, s clipped to [0, s_max], ṡ, F) where eq. (1)'s residual is due; sign
    +1 apply, −1 release, 0 none (the pad slower than MIN_FEEL_SPEED)."""
    if speed > MIN_FEEL_SPEED:
        sign = 1.0
    elif speed < -MIN_FEEL_SPEED:
        sign = -1.0
    else:
        return 0.0, s, speed, force
    if 0.0 > s:
        s = 0.0
    if params[0].travel_limit < s:
        s = params[0].travel_limit
    return sign, s, speed, force


@jit
def feel_sample(params, state, time, pedal_travel, pad_force_measured):
    """Push one sample into the residual's history; return the point now due.

    The pad speed is a central difference at interior samples and one-sided at
    the first (as ``numpy.gradient``): the first point is due at the second
    sample, each later one a sample late.  Returns (sign, s, ṡ, F) as
    :func:`_residual_point` (sign 0: nothing due).
    """
    a = state[0]
    n = a.history_samples
    if n == 0.0:
        a.h0_time = time
        a.h0_travel = pedal_travel
        a.h0_force = pad_force_measured
        a.history_samples = 1.0
        return 0.0, 0.0, 0.0, 0.0
    if n == 1.0:                 # first sample: one-sided difference
        a.h1_time = time
        a.h1_travel = pedal_travel
        a.h1_force = pad_force_measured
        a.history_samples = 2.0
        speed = (a.h1_travel - a.h0_travel) / (a.h1_time - a.h0_time)
        return _residual_point(params, a.h0_travel, a.h0_force, speed)
    speed = (pedal_travel - a.h0_travel) / (time - a.h0_time)   # interior: central difference
    t1, s1, f1 = a.h1_time, a.h1_travel, a.h1_force
    a.h0_time = t1
    a.h0_travel = s1
    a.h0_force = f1
    a.h1_time = time
    a.h1_travel = pedal_travel
    a.h1_force = pad_force_measured
    return _residual_point(params, s1, f1, speed)


@jit
def feel_finish(params, state):
    """The last point of the residual (one-sided difference), once; as :func:`feel_sample`."""
    a = state[0]
    if a.history_samples != 2.0:
        return 0.0, 0.0, 0.0, 0.0
    speed = (a.h1_travel - a.h0_travel) / (a.h1_time - a.h0_time)
    t1, s1, f1 = a.h1_time, a.h1_travel, a.h1_force
    a.h0_time = t1
    a.h0_travel = s1
    a.h0_force = f1
    a.history_samples = 1.0
    return _residual_point(params, s1, f1, speed)


@jit
def feel_residual(state, residual):
    """Add one residual F − [f(s) ± F_c(s) + d(s)·ṡ] (N) to the metrics ``state``."""
    a = state[0]
    a.residual_samples += 1.0
    a.residual_sum2 += residual * residual
    x = abs(residual)
    if x > a.residual_peak:
        a.residual_peak = x


@jit
def feel_law(feel, sign, s, speed):
    """Eq. (1)'s force G(s) + d(s)·ṡ (N) of the apply (sign +1) or release (−1) set.

    The solver's compiled kernel on its params ``feel``
    (:func:`bbw_mj.feel.solver.pedal_feel_params`): the law the solver integrates,
    within ~1e-15 relative of the profile's numpy functions (numpy's SIMD expm1 and
    pow against the C library's).
    """
    base = int(feel[FEEL_APPLY]) if sign > 0.0 else int(feel[FEEL_RELEASE])
    g, _, d, _ = feel_kernel(feel, base, s)
    return g + d * speed


@jit
def metrics_feel_sample(params, feel, state, time, pedal_travel, pad_force_measured):
    """:func:`feel_sample` and, where a point is due, its residual with :func:`feel_law`
    (the compiled driver's one call per sample)."""
    sign, s, speed, force = feel_sample(params, state, time, pedal_travel, pad_force_measured)
    if sign != 0.0:
        feel_residual(state, force - feel_law(feel, sign, s, speed))


@jit
def metrics_feel_finish(params, feel, state):
    """:func:`feel_finish` with :func:`feel_law` (the last point of a run)."""
    sign, s, speed, force = feel_finish(params, state)
    if sign != 0.0:
        feel_residual(state, force - feel_law(feel, sign, s, speed))


class MetricsSink:
    """Accumulates the metrics sample by sample (a :class:`bbw_mj.loop.simulate.Sink`).

    The accumulators are :func:`metrics_sample` and :func:`metrics_feel_sample` on
    :attr:`state` (eq. 1's law at a due point: :func:`feel_law`, the solver's kernel),
    the same calls the compiled loop makes.
    """

    def __init__(self, profile=None):
        self.profile = profile
        self.params = metrics_params(profile)
        #: The feel's compiled parameters (eq. 1's law at the residual's points).
        self.feel = pedal_feel_params(profile) if profile is not None else np.zeros(1)
        self.state = metrics_state()
        self.period = None

    @property
    def n(self) -> int:
        """Samples seen."""
        return int(self.state["samples"][0])

    def start(self, info: dict) -> None:
        self.period = info["control_period"]

    def sample(self, index: int, v: dict, terms: dict | None = None) -> None:
        metrics_sample(self.state, v["time"], v["tracking_error"], v["pedal_travel"],
                       v["travel_feel"], v["valve_command"], v["valve_command_unsaturated"],
                       v["p1"], v["p2"], v["piston_force"], v["flow_1"], v["flow_2"],
                       v["piston_velocity"], v["piston_position"], v["pad_force"],
                       v["loop_gap"])
        if self.profile is not None:
            metrics_feel_sample(self.params, self.feel, self.state, v["time"],
                                v["pedal_travel"], v["pad_force_measured"])

    def finish(self, status: str, message: str = "") -> None:
        if self.profile is not None:
            metrics_feel_finish(self.params, self.feel, self.state)

    def metrics(self, warnings: dict | None = None, cavitation_steps: int = 0) -> dict[str, float]:
        a = {name: float(self.state[name][0]) for name in METRICS_STATE.names}
        n = max(a["samples"], 1.0)
        m = {
            "peak_piston_error_m": a["peak_error"],
            "rms_piston_error_m": math.sqrt(a["sum_error2"] / n),
            "time_of_peak_error_s": a["time_of_peak_error"],
            "peak_travel_error_m": a["peak_travel_error"],
            "rms_travel_error_m": math.sqrt(a["sum_travel_error2"] / n),
            "peak_valve_command": a["peak_valve"],
            "saturation_time_s": a["saturated_samples"] * (self.period or 0.0),
            "p1_min_Pa": a["p1_min"], "p1_max_Pa": a["p1_max"],
            "p2_min_Pa": a["p2_min"], "p2_max_Pa": a["p2_max"],
            "peak_piston_force_N": a["peak_force"], "peak_flow_m3ps": a["peak_flow"],
            "peak_piston_speed_mps": a["peak_speed"],
            "stroke_min_m": a["stroke_min"], "stroke_max_m": a["stroke_max"],
            "peak_travel_m": a["travel_max"], "peak_pad_force_N": a["pad_force_max"],
            "max_loop_gap_m": a["gap_max"],
            "cavitation_steps": float(cavitation_steps),
            "mujoco_warnings": float(sum((warnings or {}).values())),
        }
        if self.profile is not None:
            k = a["residual_samples"]
            m["feel_force_residual_rms_N"] = math.sqrt(a["residual_sum2"] / k) if k else 0.0
            m["feel_force_residual_peak_N"] = a["residual_peak"]
        return {key: float(val) for key, val in m.items()}


def compute_metrics(result, profile=None) -> dict[str, float]:
    """The metrics of a finished run's arrays (same code as the online sink)."""
    if result.metrics is not None and (profile is None) == (result.metrics_profile is None):
        return dict(result.metrics)
    return metrics_from_channels(result.channels, result.timing.control_period, profile,
                                 result.warnings, result.cavitation_steps)


class ChannelMetrics:
    """The metrics of channel arrays given in consecutive pieces (:meth:`add`), through
    the online sink: a long log read chunk by chunk gives the metrics of all its samples."""

    def __init__(self, control_period: float, profile=None):
        self.sink = MetricsSink(profile)
        self.sink.start({"control_period": control_period})
        self.k = 0

    def add(self, ch) -> None:
        names = [name for name in SAMPLE_CHANNELS if name in ch]
        sink = self.sink
        columns = [np.asarray(ch[name], dtype=float).tolist() for name in names]
        for k, values in enumerate(zip(*columns)):   # Python floats, as float(x[k]) gives
            sink.sample(self.k + k, dict(zip(names, values)))
        self.k += len(ch["time"])

    def metrics(self, warnings=None, cavitation_steps: int = 0) -> dict[str, float]:
        self.sink.finish("ok")
        return self.sink.metrics(warnings, cavitation_steps)


def metrics_from_channels(ch, control_period: float, profile=None, warnings=None,
                          cavitation_steps: int = 0) -> dict[str, float]:
    """The metrics of channel arrays (a result or a log read back), through the online sink."""
    m = ChannelMetrics(control_period, profile)
    m.add(ch)
    return m.metrics(warnings, cavitation_steps)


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
