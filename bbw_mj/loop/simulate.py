"""The closed loop: :func:`simulate` drives the sample kernel over a run, in chunks.

The loop owns timing (:class:`~bbw_mj.loop.timing.LoopTiming`: the control
period T is a whole multiple of the physics step).  At each sample t_k = k·T the
kernel of :mod:`bbw_mj.loop.compiled` reads the sensors, runs the reference
generator and the controller exactly once, holds the valve command for the next
T (zero-order hold, as on the rig's real-time computer), pushes the driver's
force (perpendicular to the lever, the scenario's value at the period's
midpoint) onto the pad and steps the rig.  :func:`simulate` is the driver around
it: it builds the run, runs its chunks (compiled, or with a Python controller
between the kernel's two halves), records each chunk's rows of
:data:`~bbw_mj.loop.channels.CHANNELS` into arrays, hands them to the injected
sinks (MCAP writer, progress bar), checks for a stop request between chunks and
turns a sample's outcome into the error it means.  The online metrics
(:mod:`bbw_mj.loop.metrics`) are computed in the kernel.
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
from bbw_mj.loop.channels import CHANNELS, COLUMN, ROW
from bbw_mj.loop.compiled import (BAD_COMMAND, BAD_FORCE, DIVERGED, RUN_DONE, CompiledChunks,
                                  LoopRun, PythonChunks, chunks_of)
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

    With ``compiled`` (the default) a :class:`bbw_mj.controllers.base.CompiledController`
    (the built-ins are) on the compiled hydraulics runs in chunks of
    :func:`bbw_mj.loop.compiled.run_samples`; any other controller, or the Python
    hydraulics, runs sample by sample with the same compiled halves of the sample around
    the controller's Python ``update``: the same results bit for bit.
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
    dt = timing.physics_step
    metrics_sink = MetricsSink(profile)
    sinks = [metrics_sink, *sinks]
    # One row per sample (split into arrays at the end).
    rows = np.empty(n_samples if record else 0, ROW)
    terms: dict[str, np.ndarray] = {}
    info = {"testbed": testbed.name, "scenario": scenario.name, "controller": controller.name,
            "control_period": control_period, "physics_step": dt, "samples": n_samples,
            "duration": (n_samples - 1) * control_period}
    for sink in sinks:
        sink.start(info)

    status, message = "ok", ""
    wall_start = perf_counter()
    mj_messages: list[str] = []          # MuJoCo's warnings, never MUJOCO_LOG.TXT
    chunks = None
    try:
        with collected_warnings(mj_messages):
            rig.reset_to_rest(None if init is None else lambda: init(model, data, plant))
            refgen.reset(0.0)
            run = LoopRun(data=data, rig=rig, plant=plant, refgen=refgen, sensors=sens,
                          sensor_config=sensor_cfg, scenario=scenario,
                          metrics_sink=metrics_sink, timing=timing, n_samples=n_samples,
                          record_terms=record or bool(sinks[1:]))
            chunks = chunks_of(run, controller, compiled)
            info["compiled"] = isinstance(chunks, CompiledChunks)
            _run_chunks(chunks, n_samples, control_period, sinks[1:], rig,
                        rows if record else None, terms if record else None)
    except SimulationDiverged as err:
        status, message = "diverged", str(err)
        raise
    except KeyboardInterrupt as err:     # Ctrl-C, or a handler's subclass carrying .signum
        by = signal.Signals(getattr(err, "signum", signal.SIGINT)).name
        # (the compiled loop's sample index is not known here: the event's time says it)
        where = ("" if not isinstance(chunks, PythonChunks)
                 else f" at t = {chunks.k * control_period:.6f} s")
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
    #: inside the physics steps: both loops step inside the compiled sample_out, which
    #: cannot tell them apart: NaN
    info["wall_physics_s"] = math.nan
    # A run that stopped early (divergence) raised above; here every row is filled.
    ch = {name: rows[name].copy() for name in CHANNELS} if record else {}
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


def _run_chunks(chunks, n_samples: int, period: float, sinks, rig: Rig,
                rows: np.ndarray | None, terms: dict | None) -> int:
    """Run every sample in chunks of ``chunks`` (:class:`CompiledChunks` or
    :class:`PythonChunks`; the online metrics are computed inside); record and hand each
    chunk to ``sinks``; returns the last sample's index.  Raises what a sample's outcome
    says: the divergence, a non-finite command or measured pad force."""
    n_chunk = min(CHUNK_SAMPLES, n_samples)
    buffer = np.empty(n_chunk, ROW)
    columns = buffer.view(np.float64).reshape(n_chunk, len(CHANNELS))    # the same memory
    term_buffer = np.empty((n_chunk, chunks.n_terms))
    python = isinstance(chunks, PythonChunks)
    chunked = [] if python else [s for s in sinks if hasattr(s, "samples")]
    others = [s for s in sinks if s not in chunked]
    k0 = 0
    while True:
        k1 = min(k0 + n_chunk, n_samples)
        outcome, k, code = chunks.run(k0, k1, buffer, term_buffer)
        filled = (k + 1 if outcome in (RUN_DONE, DIVERGED) else k) - k0
        if rows is not None:
            rows[k0:k0 + filled] = buffer[:filled]
            if python:
                _record_term_dicts(terms, chunks.term_dicts[:filled], k0, n_samples)
            else:
                for j, name in enumerate(chunks.controller.term_names):
                    arr = terms.get(name)
                    if arr is None:
                        arr = terms[name] = np.full(n_samples, np.nan)
                    arr[k0:k0 + filled] = term_buffer[:filled, j]
        with _interrupts_deferred():     # a sink is never left inside a half-written chunk
            for sink in chunked:
                sink.samples(k0, columns[:filled], term_buffer[:filled], chunks.terms_of)
            if others:
                for i in range(filled):
                    values = dict(zip(CHANNELS, columns[i].tolist()))
                    step_terms = (chunks.term_dicts[i] if python
                                  else chunks.terms_of(term_buffer[i]))
                    for sink in others:
                        sink.sample(k0 + i, values, step_terms)
        if outcome == RUN_DONE:
            return k
        check_stop()                     # an executor's thread told to stop (--threads)
        t = k * period
        if outcome == DIVERGED:
            raise rig.divergence(t + period, code)
        if outcome == BAD_COMMAND:
            valve = float(columns[k - k0, COLUMN["valve_command"]])
            raise SimulationDiverged(t, f"non-finite valve command {valve!r} from controller "
                                     f"'{chunks.controller.name}'", rig.state())
        if outcome == BAD_FORCE:
            from bbw_mj.feel.solver import check_step_inputs
            check_step_inputs(float(columns[k - k0, COLUMN["pad_force_measured"]]), period)
            raise SimulationDiverged(t, "non-finite measured pad force", rig.state())
        k0 = k


def _record_term_dicts(terms: dict, dicts: list, k0: int, n_samples: int) -> None:
    """A Python controller's terms of samples k0, k0 + 1, … into ``terms`` (an array per
    name, NaN where a sample did not name it)."""
    for i, step_terms in enumerate(dicts):
        for name, value in step_terms.items():
            arr = terms.get(name)
            if arr is None:
                arr = terms[name] = np.full(n_samples, np.nan)
            arr[k0 + i] = value
