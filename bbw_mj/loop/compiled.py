"""The sample kernel: one control sample as two compiled halves, split at the controller call.

* :func:`sample_in` — the rig read at the sample (pedal angle, pressures, the strain
  gauge), the sensor models and the reference generator (eq. 1, the state-variable
  filter, the kinematics): the measurement and the reference the controller takes;
* the controller — ``reset`` at the first sample, then ``update``;
* :func:`sample_out` — the command checked and applied, the sample's row of
  channels (:func:`bbw_mj.loop.channels.write_row`) and the controller's terms, the
  online metrics, the driver's push on the pad and the physics steps of the period
  (:func:`bbw_mj.rig.stepping.step_period`, sensors in its last step only), then the
  state check.

Both halves work on the run's state (:class:`LoopRun`): its constants
(:data:`LOOP_PARAMS`), the sample's quantities (:data:`SAMPLE`: what
:func:`sample_in` read and computed, what :func:`sample_out` adds), both numpy
record arrays read by field name, and the blocks' own params and state arrays
(sensors, feel, filter, kinematics, metrics), which their Python classes own.  The
rig's physics is the handle of :mod:`bbw_mj.rig.stepping`, passed through unopened.

Two drivers of a chunk of samples, the same halves in both:

* :class:`CompiledChunks` — :func:`run_samples` runs a chunk in one compiled call
  (no Python inside, the GIL released) for a
  :class:`~bbw_mj.controllers.base.CompiledController` on the compiled hydraulics.
  The controller reaches it as two first-class function arguments
  (``numba.types.FunctionType`` of :data:`~bbw_mj.controllers.base.RESET_SIGNATURE` and
  :data:`~bbw_mj.controllers.base.UPDATE_SIGNATURE`): one specialization of
  :func:`run_samples`, cached on disk, serves every compiled controller, the built-ins
  too; the controller's functions are compiled (and cached) on their own.
* :class:`PythonChunks` — any other controller (a Python object of the protocol), or
  the Python hydraulic callbacks: per sample, :func:`sample_in`, the controller's
  Python ``reset``/``update``, :func:`sample_out`.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.core import types

from bbw_mj.feel.reference import reference_step
from bbw_mj.feel.solver import PHASE_NAMES
from bbw_mj.jit import jit, mark_compiled
from bbw_mj.loop.channels import write_row
from bbw_mj.loop.metrics import metrics_feel_sample, metrics_sample
from bbw_mj.params.scenarios import scenario_force
from bbw_mj.rig.accessor import STATE_OK, gap_between, push_pad
from bbw_mj.rig.plant_layout import S_OPENING, S_Q1, S_Q2
from bbw_mj.rig.stepping import seal_friction, state_check, step_period
from bbw_mj.rig.sensors import sensor_sample
from bbw_mj.signals import Measurement, Reference
from bbw_mj.controllers.base import RESET_SIGNATURE, UPDATE_SIGNATURE, CompiledController

_F, _I = np.float64, np.int64
#: The loop's constants of a run (one record): the control period T and T/2, s; 1/r2,
#: r2 (m), the piston areas A1, A2 (m²); the samples of the run; physics steps per
#: period; indices into MjData's arrays (pedal and piston qpos, piston dof, first
#: chamber activation, the strain gauge's sensordata, the valve's ctrl, the pad's body
#: and site, the rod's eye and end sites); whether the sensors are noisy, eq. (1)'s
#: residual is computed (a feel profile given), the controller's terms are recorded.
LOOP_PARAMS = np.dtype([
    ("period", _F), ("half_period", _F), ("inv_r2", _F), ("r2", _F), ("A1", _F), ("A2", _F),
    ("n_samples", _I), ("substeps", _I), ("pedal_qpos", _I), ("piston_qpos", _I),
    ("piston_dof", _I), ("act", _I), ("gauge", _I), ("actuator", _I), ("pad_body", _I),
    ("pad_site", _I), ("eye_site", _I), ("end_site", _I), ("noisy_sensors", np.bool_),
    ("feel_residual", np.bool_), ("record_terms", np.bool_)])

#: The quantities of one sample (SI), in the order they arise: the rig read at the
#: sample (the true values), the measurement, the reference (feel solution, filtered
#: travel and its derivatives, the piston's, the feel's phase code), the command,
#: then what sample_out reads of the rig and the scenario.
_MEASUREMENT = ("time_measured", "pedal_angle_measured", "p1_measured", "p2_measured",
                "pad_force_measured")
_REFERENCE = ("travel_feel", "travel_feel_velocity", "travel_ref", "travel_ref_velocity",
              "travel_ref_acceleration", "travel_ref_jerk", "piston_position_ref",
              "piston_velocity_ref", "piston_acceleration_ref", "piston_jerk_ref", "feel_phase")
SAMPLE = np.dtype([(name, _F) for name in (
    "time", "pedal_angle", "p1", "p2", "pad_force", *_MEASUREMENT, *_REFERENCE,
    "valve_command", "valve_command_unsaturated", "driver_force", "piston_position",
    "piston_velocity", "valve_opening", "flow_1", "flow_2", "seal_friction", "loop_gap")])
#: Where the measurement and the reference sit in a SAMPLE record (``record.item()``).
_M0 = SAMPLE.names.index("time_measured")
_R0 = SAMPLE.names.index("travel_feel")

#: Outcomes of a sample and of a chunk: CHUNK_DONE (the sample, or the chunk, went on),
#: RUN_DONE (the last sample recorded), DIVERGED (the state check after the period's
#: steps failed), BAD_COMMAND (the command is not finite), BAD_FORCE (the measured
#: pad force is not finite).
CHUNK_DONE, RUN_DONE, DIVERGED, BAD_COMMAND, BAD_FORCE = range(5)

#: numba types of the controller's function arguments of :func:`run_samples`.
RESET_TYPE = types.FunctionType(RESET_SIGNATURE)
UPDATE_TYPE = types.FunctionType(UPDATE_SIGNATURE)

#: Outcome of :func:`sample_out` without a physics handle (a plant whose hydraulics run
#: in Python): the sample is recorded and the pad pushed; the caller steps the rig.
STEPS_DUE = 5

#: Columns of the plant's state (bbw_mj.rig.plant_layout.STATE_FIELDS), written by its
#: compiled and its Python step alike.
PLANT_Q1, PLANT_Q2, PLANT_OPENING = S_Q1, S_Q2, S_OPENING


@jit
def sample_in(k, loop, sample, rig, sensors, reference):
    """Sample k's rig readings, measurement and reference into ``sample[0]``; returns
    CHUNK_DONE, or BAD_FORCE when the measured pad force is not finite (the reference
    is then not computed).

    ``rig``: MjData's (qpos, qvel, act, sensordata, ctrl, xfrc_applied, site_xmat,
    site_xpos); ``sensors``: (params, state, bit generator) of
    :func:`bbw_mj.rig.sensors.sensor_sample`; ``reference``: (feel params, feel state,
    filter params, filter state, kinematics params) of
    :func:`bbw_mj.feel.reference.reference_step`.
    """
    c = loop[0]
    q = sample[0]
    qpos, act, sensordata = rig[0], rig[2], rig[3]
    t = k * c.period
    phi = qpos[c.pedal_qpos]
    p1 = act[c.act]
    p2 = act[c.act + 1]
    gauge = -sensordata[c.gauge]
    q.time = t
    q.pedal_angle = phi
    q.p1 = p1
    q.p2 = p2
    q.pad_force = gauge
    if c.noisy_sensors:
        mt, mphi, mp1, mp2, mF = sensor_sample(sensors[0], sensors[1], sensors[2], t, phi,
                                               p1, p2, gauge)
    else:
        mt, mphi, mp1, mp2, mF = t, phi, p1, p2, gauge
    q.time_measured = mt
    q.pedal_angle_measured = mphi
    q.p1_measured = mp1
    q.p2_measured = mp2
    q.pad_force_measured = mF
    if not math.isfinite(mF):
        return BAD_FORCE
    s, sdot, x0, x1, x2, x3, r0, r1, r2, r3, phase = reference_step(
        reference[0], reference[1], reference[2], reference[3], reference[4], c.period,
        c.inv_r2, mF)
    q.travel_feel = s
    q.travel_feel_velocity = sdot
    q.travel_ref = x0
    q.travel_ref_velocity = x1
    q.travel_ref_acceleration = x2
    q.travel_ref_jerk = x3
    q.piston_position_ref = r0
    q.piston_velocity_ref = r1
    q.piston_acceleration_ref = r2
    q.piston_jerk_ref = r3
    q.feel_phase = float(phase)
    return CHUNK_DONE


@jit
def sample_out(k, loop, sample, valve, U, rig, plant_state, scenario, physics, metrics,
               rows, i, ctrl_out, terms, friction):
    """The rest of sample k after the controller's command (``valve`` saturated, ``U``):
    returns (outcome, code), outcome CHUNK_DONE, RUN_DONE (k is the last sample),
    BAD_COMMAND (``valve`` not finite: only ``rows[i].valve_command`` is written) or
    DIVERGED (the state check after the period's steps failed with
    :func:`bbw_mj.rig.accessor.state_code` ``code``).

    ``rows[i]`` gets the sample's channels, ``terms[i]`` the controller's ``ctrl_out``
    (when the loop records terms; a Python controller's terms are dicts: ``ctrl_out``
    empty); ``plant_state``: the hydraulics' (q1, q2, opening at PLANT_*);
    ``metrics``: (params, feel params, state) of :mod:`bbw_mj.loop.metrics`.
    """
    c = loop[0]
    q = sample[0]
    row = rows[i]
    if not math.isfinite(valve):
        row.valve_command = valve
        return BAD_COMMAND, 0
    qpos, qvel, ctrl, xfrc, site_xmat, site_xpos = rig[0], rig[1], rig[4], rig[5], rig[6], rig[7]
    ctrl[c.actuator] = valve
    q.valve_command = valve
    q.valve_command_unsaturated = U
    q.driver_force = scenario_force(scenario, q.time)
    q.piston_position = qpos[c.piston_qpos]
    q.piston_velocity = qvel[c.piston_dof]
    q.valve_opening = plant_state[PLANT_OPENING] if k else 0.0
    q.flow_1 = plant_state[PLANT_Q1]
    q.flow_2 = plant_state[PLANT_Q2]
    if physics is None:                   # (numba prunes the branch of the other type)
        q.seal_friction = friction
    else:
        q.seal_friction = seal_friction(physics)
    q.loop_gap = gap_between(site_xpos, c.eye_site, c.end_site)
    write_row(row, q, c)
    if c.record_terms:
        for j in range(len(ctrl_out)):   # (a slice assignment compiles numba's
            terms[i, j] = ctrl_out[j]     # shape-error formatting: ~17 % of a cold start)
    metrics_sample(metrics[2], row.time, row.tracking_error, row.pedal_travel,
                   row.travel_feel, row.valve_command, row.valve_command_unsaturated, row.p1,
                   row.p2, row.piston_force, row.flow_1, row.flow_2, row.piston_velocity,
                   row.piston_position, row.pad_force, row.loop_gap)
    if c.feel_residual:
        metrics_feel_sample(metrics[0], metrics[1], metrics[2], row.time, row.pedal_travel,
                            row.pad_force_measured)
    if k == c.n_samples - 1:
        return RUN_DONE, 0
    # The driver's force at the period's midpoint (midpoint rule: O(T²·F̈) ≈ 1e-3 N on
    # fast-apply), perpendicular to the lever, held over the period; then its steps.
    push_pad(xfrc, site_xmat, c.pad_body, c.pad_site,
             scenario_force(scenario, q.time + c.half_period))
    if physics is None:
        return STEPS_DUE, 0
    step_period(physics, c.substeps)
    code = state_check(physics)
    if code != STATE_OK:
        return DIVERGED, code
    return CHUNK_DONE, 0


@jit
def run_samples(k0, k1, loop, sample, rig, sensors, reference, plant_state, scenario,
                physics, metrics, ctrl_params, ctrl_state, ctrl_out, rows, terms, reset,
                update):
    """Samples k0 … k1 − 1: :func:`sample_in`, the controller's ``reset`` (at k = 0) /
    ``update`` (on ``ctrl_params``, ``ctrl_state``, ``ctrl_out``), :func:`sample_out`;
    returns (outcome, k, code): CHUNK_DONE with k = k1, or the outcome of sample k."""
    q = sample[0]
    for k in range(k0, k1):
        if sample_in(k, loop, sample, rig, sensors, reference) != CHUNK_DONE:
            rows[k - k0].pad_force_measured = q.pad_force_measured
            return BAD_FORCE, k, 0
        if k == 0:
            reset(ctrl_params, ctrl_state, q.time_measured, q.pedal_angle_measured,
                  q.p1_measured, q.p2_measured, q.pad_force_measured, q.piston_position_ref,
                  q.piston_velocity_ref, q.piston_acceleration_ref, q.piston_jerk_ref)
        valve, U = update(ctrl_params, ctrl_state, ctrl_out, q.time_measured,
                          q.pedal_angle_measured, q.p1_measured, q.p2_measured,
                          q.pad_force_measured, q.piston_position_ref, q.piston_velocity_ref,
                          q.piston_acceleration_ref, q.piston_jerk_ref)
        outcome, code = sample_out(k, loop, sample, valve, U, rig, plant_state, scenario,
                                   physics, metrics, rows, k - k0, ctrl_out, terms, 0.0)
        if outcome != CHUNK_DONE:
            return outcome, k, code
    return CHUNK_DONE, k1, 0


class LoopRun:
    """The state of one run of the loop: the records, the rig's arrays and the blocks'.

    Built once per run after the reset to rest (the physics handle is the rig's, None
    where the plant's hydraulics run in Python); the Python blocks own their params and state
    arrays, the run holds them as the halves take them.
    """

    def __init__(self, *, data, rig, plant, refgen, sensors, sensor_config, scenario,
                 metrics_sink, timing, n_samples: int, record_terms: bool):
        idx, tb = rig.index, rig.testbed
        c = self.loop = np.zeros(1, LOOP_PARAMS)
        c["period"], c["half_period"] = timing.control_period, 0.5 * timing.control_period
        c["inv_r2"], c["r2"] = refgen.inv_r2, tb.geometry.r2
        c["A1"], c["A2"] = tb.cylinder.A1, tb.cylinder.A2
        c["n_samples"], c["substeps"] = n_samples, timing.substeps
        c["pedal_qpos"], c["piston_qpos"] = idx.pedal_qpos, plant.qpos_adr
        c["piston_dof"], c["act"] = plant.dof_adr, plant.act_adr
        c["gauge"], c["actuator"] = idx.sensor_pad_force, plant.actuator_id
        c["pad_body"], c["pad_site"] = idx.pad_body, idx.pad_site
        c["eye_site"], c["end_site"] = idx.rod_eye_site, idx.rod_end_site
        c["noisy_sensors"] = not sensor_config.ideal
        c["feel_residual"] = metrics_sink.profile is not None
        c["record_terms"] = record_terms
        self.sample = np.zeros(1, SAMPLE)
        self.n_samples = n_samples
        self.plant = plant
        self.rig_object = rig
        #: Whether the compiled hydraulic step serves the plant (else the Python one:
        #: the rig is then stepped from Python after each sample_out).
        self.native_plant = plant.native
        self.plant_state = plant.state
        self.rig = (data.qpos, data.qvel, data.act, data.sensordata, data.ctrl,
                    data.xfrc_applied, data.site_xmat, data.site_xpos)
        self.sensors = (sensors.params, sensors.state, sensors.rng_pointers)
        self.reference = (refgen.feel.params_array, refgen.feel.state_array,
                          refgen.svf.params_array, refgen.svf.state_array,
                          refgen.kin.params_array)
        self.scenario = scenario.params
        self.physics = rig.physics() if plant.native else None
        self.metrics = (metrics_sink.params, metrics_sink.feel, metrics_sink.state)


class CompiledChunks:
    """A run's chunks in :func:`run_samples` (a compiled controller, compiled hydraulics)."""

    def __init__(self, run: LoopRun, controller: CompiledController):
        self.run_state = run
        self.controller = controller
        self.n_terms = len(controller.term_names)
        self.terms_of = controller.terms_of
        self._functions = controller.compiled_functions()     # compiled and checked here
        self._out = np.zeros(self.n_terms)
        self._entry = None               #: run_samples' specialization for function arguments

    @staticmethod
    def runs(controller, run: LoopRun) -> bool:
        """Whether :func:`run_samples` can run this controller on this run's plant: a
        :class:`CompiledController` with params (whose class does not override ``reset``
        or ``update`` below the class that names its compiled functions: a subclass
        that does means its Python methods) on the compiled hydraulics."""
        return (isinstance(controller, CompiledController) and run.native_plant
                and getattr(controller, "params", None) is not None
                and not _overrides_in_python(type(controller)))

    def run(self, k0: int, k1: int, rows: np.ndarray, terms: np.ndarray):
        """Samples k0 … k1 − 1 into ``rows`` (:data:`~bbw_mj.loop.channels.ROW`) and
        ``terms``: (outcome, k, code) of :func:`run_samples`."""
        r, ctl = self.run_state, self.controller
        args = (k0, k1, r.loop, r.sample, r.rig, r.sensors, r.reference, r.plant_state,
                r.scenario, r.physics, r.metrics, ctl.params, ctl.state, self._out, rows,
                terms)
        if self._entry is None:
            # numba types a compiled function passed from Python by its own identity
            # (a specialization per function, never found in the cache by a new
            # process); this one takes the signature's function types instead.
            argtypes = tuple(numba.typeof(a) for a in args)
            self._entry = run_samples.compile(argtypes + (RESET_TYPE, UPDATE_TYPE))
        outcome = self._entry(*args, *self._functions)
        mark_compiled(ctl.name)          # this loop is in the on-disk cache now
        return outcome


class PythonChunks:
    """A run's chunks sample by sample in Python: :func:`sample_in`, the controller's
    Python ``reset``/``update`` (any object of the protocol), :func:`sample_out`.

    The controller's terms are the dicts of its commands (:attr:`term_dicts`, one per
    sample of the last chunk); :attr:`k` is the sample being computed.
    """

    n_terms = 0

    def __init__(self, run: LoopRun, controller):
        self.run_state = run
        self.controller = controller
        self.term_dicts: list[dict] = []
        self.k = 0
        self._no_terms = (np.zeros(0), np.zeros((1, 0)))

    def run(self, k0: int, k1: int, rows: np.ndarray, terms: np.ndarray):
        """Samples k0 … k1 − 1 into ``rows``; (outcome, k, code) as :func:`run_samples`."""
        r, ctl = self.run_state, self.controller
        loop, sample, rig, plant_state = r.loop, r.sample, r.rig, r.plant_state
        args_in = (loop, sample, rig, r.sensors, r.reference)
        args_out = (rig, plant_state, r.scenario, r.physics, r.metrics, rows)
        python_steps = not r.native_plant
        rig_object, n_sub = r.rig_object, int(loop[0]["substeps"])
        no_terms, dicts = self._no_terms, self.term_dicts
        dicts.clear()
        for k in range(k0, k1):
            self.k = k
            if sample_in(k, *args_in) != CHUNK_DONE:
                rows[k - k0]["pad_force_measured"] = sample[0]["pad_force_measured"]
                return BAD_FORCE, k, 0
            v = sample.item(0)
            meas = Measurement(*v[_M0:_M0 + 5])
            ref = Reference(v[_R0], v[_R0 + 1], v[_R0 + 2:_R0 + 6], v[_R0 + 6:_R0 + 10],
                            PHASE_NAMES[int(v[_R0 + 10])])
            if k == 0:
                ctl.reset(meas, ref)
            cmd = ctl.update(meas, ref)
            dicts.append(cmd.terms)
            outcome, code = sample_out(k, loop, sample, float(cmd.valve),
                                       float(cmd.valve_unsaturated), *args_out, k - k0,
                                       *no_terms,
                                       rig_object.seal_friction() if python_steps else 0.0)
            if outcome == STEPS_DUE:       # the Python hydraulics: the same split step
                rig_object.step_period(n_sub)
                code = rig_object.state_code()
                outcome = CHUNK_DONE if code == STATE_OK else DIVERGED
            if outcome != CHUNK_DONE:
                return outcome, k, code
        return CHUNK_DONE, k1, 0


def _overrides_in_python(cls) -> bool:
    """Whether ``cls`` defines ``reset`` or ``update`` below the class of its compiled
    functions (its ``compiled_reset`` / ``compiled_update``)."""
    for klass in cls.__mro__:
        names = vars(klass)
        if "compiled_reset" in names or "compiled_update" in names:
            return False
        if "reset" in names or "update" in names:
            return True
    return False


def chunks_of(run: LoopRun, controller, compiled: bool):
    """The driver of ``run``'s chunks: :class:`CompiledChunks` where it can run (and
    ``compiled``), else :class:`PythonChunks`."""
    if compiled and CompiledChunks.runs(controller, run):
        return CompiledChunks(run, controller)
    return PythonChunks(run, controller)


__all__ = ["LOOP_PARAMS", "SAMPLE", "sample_in", "sample_out", "run_samples", "LoopRun",
           "CompiledChunks", "PythonChunks", "chunks_of"]
