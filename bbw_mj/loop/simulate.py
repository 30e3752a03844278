"""The closed loop: :func:`simulate` steps the rig, samples the sensors, holds the valve command.

The loop owns timing (:class:`~bbw_mj.loop.timing.LoopTiming`: the control
period T is a whole multiple of the physics step).  At each sample t_k = k·T it
reads the sensors, runs the reference generator and the controller exactly
once, holds the valve command for the next T (zero-order hold, as on the rig's
real-time computer), and pushes the driver's force (perpendicular to the lever,
the scenario's value at the period's midpoint) onto the pad.  Each sample holds
every channel of :data:`~bbw_mj.loop.channels.CHANNELS` by name; it is recorded
into arrays and handed to the injected sinks (MCAP writer, progress bar, the
online metrics of :mod:`bbw_mj.loop.metrics`).  The rig's quantities come from
one :class:`~bbw_mj.rig.accessor.Rig`.
"""

from __future__ import annotations

import contextlib
import html
import math
import signal
import threading
from dataclasses import dataclass, field
from time import perf_counter
from typing import Protocol, Sequence

import mujoco
import numpy as np

from bbw_mj.errors import ParameterError, SimulationDiverged
from bbw_mj.interrupts import RUN_SIGNALS, check_stop
from bbw_mj.feel.profile import check_travel
from bbw_mj.feel.reference import ReferenceGenerator
from bbw_mj.loop.channels import CHANNELS, COLUMN, FEEL_PHASE, check_sample, row_of
from bbw_mj.loop.compiled import (BAD_COMMAND, BAD_FORCE, DIVERGED, RUN_DONE, CompiledLoop)
from bbw_mj.loop.metrics import MetricsSink
from bbw_mj.loop.timing import LoopTiming
from bbw_mj.params.scenarios import Scenario
from bbw_mj.params.sensors import SensorConfig
from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.kinematics import LeverKinematics
from bbw_mj.rig.accessor import Rig
from bbw_mj.rig.mj_warnings import collected_warnings, warning_counts
from bbw_mj.rig.sensors import Sensors
from bbw_mj.rig.spec import build_spec


class Sink(Protocol):
    """Receives the run as it happens (e.g. the MCAP writer, a progress bar).

    ``sample`` gets one sample's channels by name (SI) and the controller's named
    terms.  A sink may also offer ``samples(start_index, rows, term_rows, terms_of)``:
    the compiled loop then hands it each chunk at once (rows in
    :data:`~bbw_mj.loop.channels.CHANNELS` order; ``terms_of(row)`` names a term row),
    and it must record what ``sample`` would (``bbw_mj.logs.mcap.McapSink`` does).
    """

    def start(self, info: dict) -> None: ...

    def sample(self, index: int, values: dict, terms: dict) -> None: ...

    def finish(self, status: str, message: str = "") -> None: ...


@dataclass
class SimResult:
    """Arrays of every channel at the control rate, plus run facts."""

    channels: dict[str, np.ndarray]
    terms: dict[str, np.ndarray]
    timing: LoopTiming
    warnings: dict[str, int]
    cavitation_steps: int
    info: dict = field(default_factory=dict)
    metrics: dict | None = None          #: online metrics (always computed)
    metrics_profile: object = None       #: the feel profile they were computed with

    def __getitem__(self, name: str) -> np.ndarray:
        return self.channels[name]

    def to_pandas(self, terms: bool = True):
        """One DataFrame of every channel, indexed by ``time`` (s), with the controller's
        terms as columns ``ctl.NAME`` if ``terms``; SI units as in CHANNELS.  Needs
        pandas (``pip install pandas``); a run with ``record=False`` has no arrays."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("SimResult.to_pandas needs pandas: pip install pandas") from None
        if not self.channels:
            raise ValueError("this result kept no arrays (simulate(..., record=False))")
        columns = dict(self.channels)
        if terms:
            columns.update({f"ctl.{k}": v for k, v in self.terms.items()})
        return pd.DataFrame(columns).set_index("time")

    def _repr_html_(self) -> str:
        """The run's facts and its metrics table (SI units), for Jupyter."""
        rows = "".join(f"<tr><td>{html.escape(name)}</td><td style='text-align:right'>"
                       f"{value:.6g}</td><td>{html.escape(unit)}</td></tr>"
                       for name, value, unit in _metric_rows(self.metrics or {}))
        n = len(self.channels.get("time", ()))
        facts = (f"{n} samples at {1.0 / self.timing.control_period:g} Hz, physics step "
                 f"{self.timing.physics_step:g} s; warnings: "
                 f"{html.escape(str(self.warnings or 'none'))}")
        return (f"<div><b>SimResult</b> — {facts}<table><thead><tr><th>metric</th>"
                f"<th>value</th><th>unit</th></tr></thead><tbody>{rows}</tbody></table></div>")


#: Unit of a metric by its name's suffix (loop.metrics: SI units in every key's suffix).
_SUFFIX_UNITS = (("_m3ps", "m³/s"), ("_mps", "m/s"), ("_Pa", "Pa"), ("_N", "N"),
                 ("_s", "s"), ("_m", "m"))


def _metric_rows(metrics: dict):
    """(name without its unit suffix, value, unit) per metric."""
    for name, value in metrics.items():
        unit = ""
        for suffix, u in _SUFFIX_UNITS:
            if name.endswith(suffix):
                name, unit = name[: -len(suffix)], u
                break
        yield name, float(value), unit


def simulate(testbed: Testbed, profile, scenario: Scenario, controller, *,
             control_period: float = 1e-4, physics_step: float | None = None,
             sensors: SensorConfig | None = None, duration: float | None = None,
             sinks: Sequence[Sink] = (), reference_filter: dict | None = None,
             controller_testbed: Testbed | None = None, init=None,
             record: bool = True, compiled: bool = True) -> SimResult:
    """Run one closed-loop case; return every channel at the control rate.

    ``controller`` is an object of the protocol in :mod:`bbw_mj.controllers.base`, built
    for ``control_period``; the reference generator uses the controller's own
    model (``controller_testbed``, default ``controller.model`` or the plant).
    ``init(model, data, plant)`` may change the state after the reset to rest
    (tests start from an offset).  ``record=False`` keeps no arrays (memory flat
    in the run's length: the sinks and the online metrics see every sample).
    Raises :class:`SimulationDiverged` (after finishing the sinks) when the
    state becomes non-finite or non-physical (:meth:`Rig.check_state`).

    With ``compiled`` (the default) a run whose blocks all have a compiled form (the
    built-in controllers or a :class:`bbw_mj.controllers.base.CompiledController`, the
    compiled hydraulics) runs in chunks of :func:`bbw_mj.loop.compiled.run_samples`,
    with the same results bit for bit; any other controller runs sample by sample
    in Python.
    """
    check_travel(profile, testbed)
    spec = build_spec(testbed, timestep=physics_step)
    model = spec.compile()
    timing = LoopTiming(model.opt.timestep, control_period)
    if abs(getattr(controller, "period", control_period) - control_period) > 1e-12:
        raise ParameterError("control_period", control_period,
                             f"the controller's period {controller.period:g} s",
                             "controller built for another period")
    data = mujoco.MjData(model)
    rig = Rig(model, data, testbed)
    idx = rig.index
    plant = rig.plant
    ctrl_model = controller_testbed or getattr(controller, "model", None) or testbed
    kin_ctrl = LeverKinematics.from_testbed(ctrl_model)
    refgen = ReferenceGenerator(profile, kin_ctrl, control_period, **(reference_filter or {}))
    sensor_cfg = sensors or SensorConfig()
    sens = Sensors(sensor_cfg, testbed.geometry.phi_max)
    T = duration if duration is not None else scenario.duration
    if not (math.isfinite(T) and 0 <= T <= 3600):
        raise ParameterError("duration", T, "0 <= duration <= 3600 s")
    n_samples = int(math.floor(T / control_period + 1e-9)) + 1
    n_sub = timing.substeps
    dt = timing.physics_step
    r2 = testbed.geometry.r2
    A1, A2 = testbed.cylinder.A1, testbed.cylinder.A2
    metrics_sink = MetricsSink(profile)
    sinks = [metrics_sink, *sinks]
    # One row per sample, columns in CHANNELS order (split into arrays at the end).
    rows = np.empty((n_samples if record else 0, len(CHANNELS)))
    terms: dict[str, np.ndarray] = {}
    info = {"testbed": testbed.name, "scenario": scenario.name, "controller": controller.name,
            "control_period": control_period, "physics_step": dt, "samples": n_samples,
            "duration": (n_samples - 1) * control_period}
    for sink in sinks:
        sink.start(info)

    qa, da, aa = plant.qpos_adr, plant.dof_adr, plant.act_adr
    pedal_qpos, gauge = idx.pedal_qpos, idx.sensor_pad_force
    qpos, qvel, act, sensordata, ctrl = data.qpos, data.qvel, data.act, data.sensordata, data.ctrl
    actuator = plant.actuator_id
    apply_pad_force, seal_friction = rig.apply_pad_force, rig.seal_friction
    loop_gap, check_state = rig.loop_gap, rig.check_state
    f = float
    status, message = "ok", ""
    k = 0
    half_period = 0.5 * control_period
    wall_physics, wall_start = 0.0, perf_counter()
    mj_messages: list[str] = []          # MuJoCo's warnings, never MUJOCO_LOG.TXT
    try:
        with collected_warnings(mj_messages):
            rig.reset_to_rest(None if init is None else lambda: init(model, data, plant))
            refgen.reset(0.0)
            compiled_loop = None if not compiled else CompiledLoop.of(
                model=model, data=data, rig=rig, plant=plant, controller=controller,
                refgen=refgen, sensors=sens, sensor_config=sensor_cfg, scenario=scenario,
                metrics_sink=metrics_sink, timing=timing, n_samples=n_samples,
                record_terms=record or bool(sinks[1:]))
            info["compiled"] = compiled_loop is not None
            if compiled_loop is not None:
                k = _run_compiled(compiled_loop, n_samples, control_period, sinks[1:], rig,
                                  rows if record else None, terms if record else None)
            else:
                for k in range(n_samples):
                    t = k * control_period
                    phi = qpos[pedal_qpos]
                    p1, p2 = act[aa], act[aa + 1]
                    gauge_force = -sensordata[gauge]
                    meas = sens.sample(t, phi, p1, p2, gauge_force)
                    ref = refgen.step(meas.pad_force)
                    if k == 0:
                        controller.reset(meas, ref)
                    cmd = controller.update(meas, ref)
                    if not math.isfinite(cmd.valve):
                        raise SimulationDiverged(t, f"non-finite valve command {cmd.valve!r} from "
                                                 f"controller '{controller.name}'",
                                                 rig.state())
                    ctrl[actuator] = cmd.valve
                    s_k = qpos[qa]
                    tf, pk = ref.travel_f, ref.piston
                    values = {
                        "time": f(t),
                        "driver_force": f(scenario.force_at(t)),
                        "pad_force": f(gauge_force),
                        "pad_force_measured": f(meas.pad_force),
                        "pedal_angle": f(phi),
                        "pedal_angle_measured": f(meas.pedal_angle),
                        "pedal_travel": f(r2 * phi),
                        "travel_feel": f(ref.travel),
                        "travel_feel_velocity": f(ref.travel_velocity),
                        "travel_ref": f(tf[0]),
                        "travel_ref_velocity": f(tf[1]),
                        "travel_ref_acceleration": f(tf[2]),
                        "travel_ref_jerk": f(tf[3]),
                        "piston_position_ref": f(pk[0]),
                        "piston_velocity_ref": f(pk[1]),
                        "piston_acceleration_ref": f(pk[2]),
                        "piston_jerk_ref": f(pk[3]),
                        "piston_position": f(s_k),
                        "piston_velocity": f(qvel[da]),
                        "tracking_error": f(pk[0] - s_k),
                        "p1": f(p1),
                        "p2": f(p2),
                        "p1_measured": f(meas.p1),
                        "p2_measured": f(meas.p2),
                        "valve_command": f(cmd.valve),
                        "valve_command_unsaturated": f(cmd.valve_unsaturated),
                        "valve_opening": f(plant.valve_opening) if k else 0.0,
                        "flow_1": f(plant.q1),
                        "flow_2": f(plant.q2),
                        "piston_force": f(p1 * A1 - p2 * A2),
                        "seal_friction": seal_friction(),
                        "loop_gap": loop_gap(),
                        "feel_phase": FEEL_PHASE[ref.phase],
                    }
                    if k == 0:
                        check_sample(values)
                    if record:
                        rows[k] = row_of(values)
                        for name, value in cmd.terms.items():
                            arr = terms.get(name)
                            if arr is None:
                                arr = terms[name] = np.full(n_samples, np.nan)
                            arr[k] = value
                    for sink in sinks:
                        sink.sample(k, values, cmd.terms)
                    if k == n_samples - 1:
                        break
                    check_stop()
                    # The driver's force at the period's midpoint, held over the period
                    # (midpoint rule: O(T²·F̈) ≈ 1e-3 N on fast-apply), perpendicular
                    # to the lever; then the physics steps of the period.  The sensors
                    # are read at samples only, so MuJoCo computes them in the last
                    # step alone (they do not act on the dynamics: same state, bit for
                    # bit; the force sensor's pass is ~8 % of a step, docs/performance.md).
                    apply_pad_force(scenario.force_at(t + half_period))
                    w0 = perf_counter()
                    rig.step_period(n_sub)
                    wall_physics += perf_counter() - w0
                    check_state(t + control_period)
    except SimulationDiverged as err:
        status, message = "diverged", str(err)
        raise
    except KeyboardInterrupt as err:     # Ctrl-C, or a handler's subclass carrying .signum
        by = signal.Signals(getattr(err, "signum", signal.SIGINT)).name
        # (the compiled loop's sample index is not known here: the event's time says it)
        where = "" if info.get("compiled") else f" at t = {k * control_period:.6f} s"
        status, message = "interrupted", f"interrupted by {by}{where}"
        raise
    except Exception as err:  # noqa: BLE001 - the sinks must close on any error
        status, message = "error", f"{type(err).__name__}: {err}"
        raise
    finally:
        failed = None                    # every sink is finished, whatever fails first
        for sink in sinks:
            try:
                for text in mj_messages if hasattr(sink, "warning") else ():
                    sink.warning(float(data.time), f"MuJoCo: {text}")  # (at MuJoCo's stop)
            except Exception as err:     # noqa: BLE001 - finish it all the same
                failed = failed or err
            try:
                sink.finish(status, message)
            except Exception as err:     # noqa: BLE001
                failed = failed or err
        if failed is not None:
            raise failed
    warnings = warning_counts(data)
    info["status"] = status
    # Wall-clock profile of the run (not logged: logs hold only simulation results).
    info["wall_s"] = perf_counter() - wall_start
    #: inside mj_step (MuJoCo + hydraulics); the compiled loop cannot tell it apart: NaN
    info["wall_physics_s"] = math.nan if info.get("compiled") else wall_physics
    # A run that stopped early (divergence) raised above; here every row is filled.
    ch = {name: rows[:, i].copy() for i, name in enumerate(CHANNELS)} if record else {}
    return SimResult(ch, terms, timing, warnings, plant.cavitation_steps, info,
                     metrics_sink.metrics(warnings, plant.cavitation_steps), profile)




@contextlib.contextmanager
def _interrupts_deferred():
    """Hold SIGINT, SIGTERM and SIGHUP arriving inside the block until its end, then do
    what each would have done (its previous handler; the default: KeyboardInterrupt for
    SIGINT, the default action of the others): the compiled loop spends most of its
    Python time inside the sinks, and the MCAP writer must not be interrupted between two
    records.  Only the main thread receives signals; elsewhere the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = {}
    try:
        for signum in RUN_SIGNALS:
            previous[signum] = signal.signal(signum, lambda n, frame: caught.append(n))
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, signal.SIG_DFL if handler is None else handler)
    for signum in dict.fromkeys(caught):     # now what would have happened, in order
        handler = previous[signum]
        if callable(handler):
            handler(signum, None)
        elif handler == signal.SIG_DFL:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            signal.raise_signal(signum)


#: Samples per call of the compiled loop (0.05 s at 10 kHz: the sinks see them a chunk late).
CHUNK_SAMPLES = 500


def _run_compiled(loop: CompiledLoop, n_samples: int, period: float, sinks, rig: Rig,
                  rows: np.ndarray | None, terms: dict | None) -> int:
    """Run every sample in compiled chunks; record and hand each to ``sinks`` (the online
    metrics are computed inside); returns the last sample's index.  Raises what the
    Python loop raises at the same sample."""
    n_chunk = min(CHUNK_SAMPLES, n_samples)
    buffer = np.empty((n_chunk, len(CHANNELS)))
    term_buffer = np.empty((n_chunk, loop.n_terms))
    names = loop.controller.term_names
    terms_of = loop.controller.terms_of
    chunked = [s for s in sinks if hasattr(s, "samples")]     # a chunk at once (MCAP writer)
    others = [s for s in sinks if not hasattr(s, "samples")]
    k0 = 0
    while True:
        k1 = min(k0 + n_chunk, n_samples)
        outcome, k, code = loop.run(k0, k1, buffer, term_buffer)
        filled = (k + 1 if outcome in (RUN_DONE, DIVERGED) else k) - k0
        if rows is not None:
            rows[k0:k0 + filled] = buffer[:filled]
            for j, name in enumerate(names):
                arr = terms.get(name)
                if arr is None:
                    arr = terms[name] = np.full(n_samples, np.nan)
                arr[k0:k0 + filled] = term_buffer[:filled, j]
        with _interrupts_deferred():     # a sink is never left inside a half-written chunk
            for sink in chunked:
                sink.samples(k0, buffer[:filled], term_buffer[:filled], terms_of)
            if others:
                for i in range(filled):
                    values = dict(zip(CHANNELS, buffer[i].tolist()))
                    step_terms = terms_of(term_buffer[i])
                    for sink in others:
                        sink.sample(k0 + i, values, step_terms)
        if outcome == RUN_DONE:
            return k
        check_stop()                     # an executor's thread told to stop (--threads)
        t = k * period
        if outcome == DIVERGED:
            raise rig.divergence(t + period, code)
        if outcome == BAD_COMMAND:
            valve = float(buffer[k - k0, COLUMN["valve_command"]])
            raise SimulationDiverged(t, f"non-finite valve command {valve!r} from controller "
                                     f"'{loop.controller.name}'", rig.state())
        if outcome == BAD_FORCE:
            from bbw_mj.feel.solver import check_step_inputs
            check_step_inputs(float(buffer[k - k0, COLUMN["pad_force_measured"]]), period)
            raise SimulationDiverged(t, "non-finite measured pad force", rig.state())
        k0 = k
