"""The compiled sample loop: a chunk of control samples and their physics steps in one call.

:func:`run_samples` is the body of :func:`bbw_mj.loop.simulate.simulate`'s loop
in compiled code: for each sample it reads the rig (pedal angle, pressures, the
strain gauge), runs the sensor models, the reference generator (eq. 1, the
state-variable filter, the kinematics), the controller (feedback linearization,
PI, the open-loop player, or a user's :class:`bbw_mj.controllers.base.CompiledController`),
writes the sample's channels (in
:data:`bbw_mj.loop.channels.CHANNELS` order) and the controller's terms into
the chunk's buffers, updates the online metrics, pushes the pad and steps
MuJoCo's C ``mj_step`` through the period (sensors computed in its last step
only), then checks the state.  Every block is the same compiled function the
Python classes call (:mod:`bbw_mj.jit`), on the arrays those classes own, so the
two paths give the same bits.  No Python runs inside a chunk; the GIL is released.

The built-in controllers are called directly (inlined by LLVM).  A user's compiled
controller reaches the loop as two first-class function arguments
(``numba.types.FunctionType`` of :data:`bbw_mj.controllers.base.RESET_SIGNATURE` and
:data:`~bbw_mj.controllers.base.UPDATE_SIGNATURE`), called through their addresses: one
specialization of :func:`run_samples` serves every such controller and is cached
on disk like the built-ins' (its cache key holds the signature, not the
function), and the user's functions are compiled (and cached, with
``cache=True``) on their own.  The built-ins' calls pass ``None`` there, and
numba prunes the user branch from their specialization.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.core import types

from bbw_mj.feel.reference import reference_step
from bbw_mj.jit import jit, mark_compiled
from bbw_mj.loop.channels import COLUMN
from bbw_mj.loop.metrics import metrics_feel_sample, metrics_sample
from bbw_mj.params.scenarios import scenario_force
from bbw_mj.rig.accessor import STATE_OK, gap_between, push_pad
from bbw_mj.rig.stepping import seal_friction, state_check, step_period
from bbw_mj.rig.sensors import sensor_sample
from bbw_mj.controllers.base import RESET_SIGNATURE, UPDATE_SIGNATURE, CompiledController
from bbw_mj.controllers.feedback_linearization import fl_reset, fl_update
from bbw_mj.controllers.open_loop import open_loop_reset, open_loop_update
from bbw_mj.controllers.pid import pid_reset, pid_update

#: Columns of the rows by channel name (numba freezes them); every channel is written.
C_TIME = COLUMN["time"]
C_DRIVER_FORCE = COLUMN["driver_force"]
C_PAD_FORCE = COLUMN["pad_force"]
C_PAD_FORCE_MEASURED = COLUMN["pad_force_measured"]
C_PEDAL_ANGLE = COLUMN["pedal_angle"]
C_PEDAL_ANGLE_MEASURED = COLUMN["pedal_angle_measured"]
C_PEDAL_TRAVEL = COLUMN["pedal_travel"]
C_TRAVEL_FEEL = COLUMN["travel_feel"]
C_TRAVEL_FEEL_VELOCITY = COLUMN["travel_feel_velocity"]
C_TRAVEL_REF = COLUMN["travel_ref"]
C_TRAVEL_REF_VELOCITY = COLUMN["travel_ref_velocity"]
C_TRAVEL_REF_ACCELERATION = COLUMN["travel_ref_acceleration"]
C_TRAVEL_REF_JERK = COLUMN["travel_ref_jerk"]
C_PISTON_POSITION_REF = COLUMN["piston_position_ref"]
C_PISTON_VELOCITY_REF = COLUMN["piston_velocity_ref"]
C_PISTON_ACCELERATION_REF = COLUMN["piston_acceleration_ref"]
C_PISTON_JERK_REF = COLUMN["piston_jerk_ref"]
C_PISTON_POSITION = COLUMN["piston_position"]
C_PISTON_VELOCITY = COLUMN["piston_velocity"]
C_TRACKING_ERROR = COLUMN["tracking_error"]
C_P1 = COLUMN["p1"]
C_P2 = COLUMN["p2"]
C_P1_MEASURED = COLUMN["p1_measured"]
C_P2_MEASURED = COLUMN["p2_measured"]
C_VALVE_COMMAND = COLUMN["valve_command"]
C_VALVE_COMMAND_UNSATURATED = COLUMN["valve_command_unsaturated"]
C_VALVE_OPENING = COLUMN["valve_opening"]
C_FLOW_1 = COLUMN["flow_1"]
C_FLOW_2 = COLUMN["flow_2"]
C_PISTON_FORCE = COLUMN["piston_force"]
C_SEAL_FRICTION = COLUMN["seal_friction"]
C_LOOP_GAP = COLUMN["loop_gap"]
C_FEEL_PHASE = COLUMN["feel_phase"]
_WRITTEN = (
    C_TIME, C_DRIVER_FORCE, C_PAD_FORCE, C_PAD_FORCE_MEASURED, C_PEDAL_ANGLE,
    C_PEDAL_ANGLE_MEASURED, C_PEDAL_TRAVEL, C_TRAVEL_FEEL, C_TRAVEL_FEEL_VELOCITY,
    C_TRAVEL_REF, C_TRAVEL_REF_VELOCITY, C_TRAVEL_REF_ACCELERATION, C_TRAVEL_REF_JERK,
    C_PISTON_POSITION_REF, C_PISTON_VELOCITY_REF, C_PISTON_ACCELERATION_REF,
    C_PISTON_JERK_REF, C_PISTON_POSITION, C_PISTON_VELOCITY, C_TRACKING_ERROR, C_P1, C_P2,
    C_P1_MEASURED, C_P2_MEASURED, C_VALVE_COMMAND, C_VALVE_COMMAND_UNSATURATED,
    C_VALVE_OPENING, C_FLOW_1, C_FLOW_2, C_PISTON_FORCE, C_SEAL_FRICTION, C_LOOP_GAP,
    C_FEEL_PHASE)
if sorted(_WRITTEN) != list(range(len(COLUMN))):
    raise ImportError("the compiled loop does not write every channel of CHANNELS once")

#: Controller kinds of the compiled loop (USER: a CompiledController's functions).
FEEDBACK_LINEARIZATION, PID, OPEN_LOOP, USER = 0, 1, 2, 3
#: numba types of the user controller's function arguments of :func:`run_samples`.
USER_RESET_TYPE = types.FunctionType(RESET_SIGNATURE)
USER_UPDATE_TYPE = types.FunctionType(UPDATE_SIGNATURE)

#: Slots of the ``ints`` argument (indices into MjData arrays and flags).
(I_SUBSTEPS, I_PEDAL_QPOS, I_PISTON_QPOS, I_PISTON_DOF, I_ACT, I_GAUGE, I_ACTUATOR, I_PAD_BODY,
 I_PAD_SITE, I_EYE_SITE, I_END_SITE, I_CONTROLLER, I_NOISY_SENSORS, I_FEEL_RESIDUAL,
 I_RECORD_TERMS, N_INTS) = range(16)
#: Slots of the ``floats`` argument (SI).
(F_PERIOD, F_R2, F_A1, F_A2, F_INV_R2, N_FLOATS) = range(6)

#: Outcomes of a chunk (the first element :func:`run_samples` returns).
CHUNK_DONE, RUN_DONE, DIVERGED, BAD_COMMAND, BAD_FORCE = range(5)

#: Columns of the plant's state (bbw_mj.rig.plant_layout.STATE_FIELDS: force, q1, q2,
#: q_leak, opening, cavitation).
PLANT_Q1, PLANT_Q2, PLANT_OPENING = 1, 2, 4


@jit
def run_samples(k0, k1, n_samples, ints, floats, physics,
                qpos, act, sensordata, ctrl, xfrc, site_xmat, site_xpos,
                plant_state, scenario, sensor_params, sensor_state, rng,
                feel_params, feel_state, svf_params, svf_state, kin_params,
                ctrl_params, ctrl_state, ctrl_out, metrics_params, metrics_feel, metrics_state,
                rows, terms, user_reset, user_update):
    """Samples k0 … k1 − 1 of a run of ``n_samples``; returns (outcome, k, code).

    ``rows[k − k0]`` gets the sample's channels, ``terms[k − k0]`` the controller's
    terms (when I_RECORD_TERMS).  ``user_reset`` / ``user_update``: None (the built-in
    of I_CONTROLLER runs) or a CompiledController's functions (on ``ctrl_*``).  outcome CHUNK_DONE: k1 reached, RUN_DONE: the last
    sample recorded, DIVERGED: the state check after sample k's steps failed with
    :func:`bbw_mj.rig.accessor.state_code` ``code``, BAD_COMMAND: the controller's
    command at sample k is not finite, BAD_FORCE: the measured pad force at k is
    not finite (the caller raises the error the Python path raises).
    """
    T = floats[F_PERIOD]
    half = 0.5 * T
    n_sub = ints[I_SUBSTEPS]
    kind = ints[I_CONTROLLER]
    qvel = physics[7]
    pq, sq, sd, a = ints[I_PEDAL_QPOS], ints[I_PISTON_QPOS], ints[I_PISTON_DOF], ints[I_ACT]
    A1, A2, r2 = floats[F_A1], floats[F_A2], floats[F_R2]
    for k in range(k0, k1):
        t = k * T
        phi = qpos[pq]
        p1 = act[a]
        p2 = act[a + 1]
        gauge = -sensordata[ints[I_GAUGE]]
        if ints[I_NOISY_SENSORS] != 0:
            mt, mphi, mp1, mp2, mF = sensor_sample(sensor_params, sensor_state, rng, t, phi,
                                                   p1, p2, gauge)
        else:
            mt, mphi, mp1, mp2, mF = t, phi, p1, p2, gauge
        if not math.isfinite(mF):
            rows[k - k0, C_PAD_FORCE_MEASURED] = mF
            return BAD_FORCE, k, 0
        s, sdot, x0, x1, x2, x3, r0, r1, r2d, r3, phase = reference_step(
            feel_params, feel_state, svf_params, svf_state, kin_params, T, floats[F_INV_R2], mF)
        if user_update is None:              # numba keeps one of the branches
            if kind == FEEDBACK_LINEARIZATION:
                if k == 0:
                    fl_reset(ctrl_params, ctrl_state, mt, mphi, mp1, mp2, mF, r0, r1, r2d, r3)
                valve, U = fl_update(ctrl_params, ctrl_state, ctrl_out, mt, mphi, mp1, mp2, mF,
                                     r0, r1, r2d, r3)
            elif kind == PID:
                if k == 0:
                    pid_reset(ctrl_params, ctrl_state, mt, mphi, mp1, mp2, mF, r0, r1, r2d, r3)
                valve, U = pid_update(ctrl_params, ctrl_state, ctrl_out, mt, mphi, mp1, mp2,
                                      mF, r0, r1, r2d, r3)
            else:
                if k == 0:
                    open_loop_reset(ctrl_params, ctrl_state, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                    0.0, 0.0)
                valve, U = open_loop_update(ctrl_params, ctrl_state, ctrl_out, 0.0, 0.0, 0.0,
                                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        else:
            if k == 0:
                user_reset(ctrl_params, ctrl_state, mt, mphi, mp1, mp2, mF, r0, r1, r2d, r3)
            valve, U = user_update(ctrl_params, ctrl_state, ctrl_out, mt, mphi, mp1, mp2, mF,
                                   r0, r1, r2d, r3)
        if not math.isfinite(valve):
            rows[k - k0, C_VALVE_COMMAND] = valve
            return BAD_COMMAND, k, 0
        ctrl[ints[I_ACTUATOR]] = valve
        s_k = qpos[sq]
        v_k = qvel[sd]
        friction = seal_friction(physics)
        gap = gap_between(site_xpos, ints[I_EYE_SITE], ints[I_END_SITE])
        row = rows[k - k0]
        row[C_TIME] = t
        row[C_DRIVER_FORCE] = scenario_force(scenario, t)
        row[C_PAD_FORCE] = gauge
        row[C_PAD_FORCE_MEASURED] = mF
        row[C_PEDAL_ANGLE] = phi
        row[C_PEDAL_ANGLE_MEASURED] = mphi
        row[C_PEDAL_TRAVEL] = r2 * phi
        row[C_TRAVEL_FEEL] = s
        row[C_TRAVEL_FEEL_VELOCITY] = sdot
        row[C_TRAVEL_REF] = x0
        row[C_TRAVEL_REF_VELOCITY] = x1
        row[C_TRAVEL_REF_ACCELERATION] = x2
        row[C_TRAVEL_REF_JERK] = x3
        row[C_PISTON_POSITION_REF] = r0
        row[C_PISTON_VELOCITY_REF] = r1
        row[C_PISTON_ACCELERATION_REF] = r2d
        row[C_PISTON_JERK_REF] = r3
        row[C_PISTON_POSITION] = s_k
        row[C_PISTON_VELOCITY] = v_k
        row[C_TRACKING_ERROR] = r0 - s_k
        row[C_P1] = p1
        row[C_P2] = p2
        row[C_P1_MEASURED] = mp1
        row[C_P2_MEASURED] = mp2
        row[C_VALVE_COMMAND] = valve
        row[C_VALVE_COMMAND_UNSATURATED] = U
        row[C_VALVE_OPENING] = plant_state[PLANT_OPENING] if k else 0.0
        row[C_FLOW_1] = plant_state[PLANT_Q1]
        row[C_FLOW_2] = plant_state[PLANT_Q2]
        row[C_PISTON_FORCE] = p1 * A1 - p2 * A2
        row[C_SEAL_FRICTION] = friction
        row[C_LOOP_GAP] = gap
        row[C_FEEL_PHASE] = float(phase)
        if ints[I_RECORD_TERMS] != 0:
            for j in range(len(ctrl_out)):   # (a slice assignment compiles numba's
                terms[k - k0, j] = ctrl_out[j]  # shape-error formatting: ~17 % of a cold start)
        metrics_sample(metrics_state, t, row[C_TRACKING_ERROR], row[C_PEDAL_TRAVEL], s, valve, U,
                       p1, p2, row[C_PISTON_FORCE], row[C_FLOW_1], row[C_FLOW_2], v_k, s_k, gauge,
                       gap)
        if ints[I_FEEL_RESIDUAL] != 0:
            metrics_feel_sample(metrics_params, metrics_feel, metrics_state, t,
                                row[C_PEDAL_TRAVEL], mF)
        if k == n_samples - 1:
            return RUN_DONE, k, 0
        # The driver's force at the period's midpoint, perpendicular to the lever;
        # the period's steps, the sensors computed in the last one only.
        push_pad(xfrc, site_xmat, ints[I_PAD_BODY], ints[I_PAD_SITE],
                 scenario_force(scenario, t + half))
        step_period(physics, n_sub)
        code = state_check(physics)
        if code != STATE_OK:
            return DIVERGED, k, code
    return CHUNK_DONE, k1, 0


class CompiledLoop:
    """The arguments of :func:`run_samples` for one run, gathered from the Python blocks.

    :meth:`of` returns None where a block has no compiled form (a controller that is
    neither a built-in nor a :class:`~bbw_mj.controllers.base.CompiledController`, duck-typed
    kinematics, the Python hydraulic callbacks): the loop then runs in Python, the
    same equations, slower.
    """

    def __init__(self, args: tuple, controller, n_terms: int, user_functions=None):
        self._args = args
        self.controller = controller
        self.n_terms = n_terms
        self._user = user_functions      #: (reset, update) of a CompiledController, or None
        self._entry = None               #: run_samples' specialization for them

    @classmethod
    def of(cls, *, model, data, rig, plant, controller, refgen, sensors, sensor_config,
           scenario, metrics_sink, timing, n_samples, record_terms: bool):
        """The compiled loop of a run, or None.
        A CompiledController's functions are compiled and checked here (its
        :meth:`~bbw_mj.controllers.base.CompiledController.compiled_functions` raises)."""
        from bbw_mj.physics.kinematics import LeverKinematics
        from bbw_mj.controllers.feedback_linearization import FeedbackLinearizingController
        from bbw_mj.controllers.open_loop import OpenLoopValve
        from bbw_mj.controllers.pid import PidController
        kinds = {FeedbackLinearizingController: FEEDBACK_LINEARIZATION, PidController: PID,
                 OpenLoopValve: OPEN_LOOP}
        kind = kinds.get(type(controller))
        plant_state = plant.state if plant.native else None
        if kind is None and isinstance(controller, CompiledController):
            kind = USER
        if (kind is None or plant_state is None or not isinstance(refgen.kin, LeverKinematics)
                or getattr(controller, "params", None) is None):
            return None
        user = controller.compiled_functions() if kind == USER else None
        idx = rig.index
        ints = np.zeros(N_INTS, dtype=np.int64)
        ints[I_SUBSTEPS] = timing.substeps
        ints[I_PEDAL_QPOS], ints[I_PISTON_QPOS] = idx.pedal_qpos, plant.qpos_adr
        ints[I_PISTON_DOF], ints[I_ACT] = plant.dof_adr, plant.act_adr
        ints[I_GAUGE], ints[I_ACTUATOR] = idx.sensor_pad_force, plant.actuator_id
        ints[I_PAD_BODY], ints[I_PAD_SITE] = idx.pad_body, idx.pad_site
        ints[I_EYE_SITE], ints[I_END_SITE] = idx.rod_eye_site, idx.rod_end_site
        ints[I_CONTROLLER] = kind
        ints[I_NOISY_SENSORS] = 0 if sensor_config.ideal else 1
        ints[I_FEEL_RESIDUAL] = 1 if metrics_sink.profile is not None else 0
        ints[I_RECORD_TERMS] = 1 if record_terms else 0
        tb = rig.testbed
        floats = np.zeros(N_FLOATS)
        floats[F_PERIOD] = timing.control_period
        floats[F_R2], floats[F_A1], floats[F_A2] = tb.geometry.r2, tb.cylinder.A1, tb.cylinder.A2
        floats[F_INV_R2] = refgen.inv_r2
        n_terms = len(controller.term_names)
        args = (n_samples, ints, floats, rig.physics(),
                data.qpos, data.act, data.sensordata, data.ctrl, data.xfrc_applied,
                data.site_xmat, data.site_xpos, plant_state,
                scenario.params, sensors.params, sensors.state, sensors.rng_pointers,
                refgen.feel.params_array, refgen.feel.state_array, refgen.svf.params_array,
                refgen.svf.state_array, refgen.kin.params_array,
                controller.params, controller.state, np.zeros(n_terms),
                metrics_sink.params, metrics_sink.feel, metrics_sink.state)
        return cls(args, controller, n_terms, user)

    def run(self, k0: int, k1: int, rows: np.ndarray, terms: np.ndarray):
        """Samples k0 … k1 − 1 into ``rows`` / ``terms``: (outcome, k, code) of
        :func:`run_samples`."""
        if self._user is None:
            outcome = run_samples(k0, k1, *self._args, rows, terms, None, None)
        else:
            if self._entry is None:
                # numba types a compiled function passed from Python by its own identity
                # (a specialization per function, never found in the cache by a new
                # process); this one takes the signature's function type instead.
                argtypes = tuple(numba.typeof(a) for a in (k0, k1, *self._args, rows, terms))
                self._entry = run_samples.compile(argtypes + (USER_RESET_TYPE,
                                                              USER_UPDATE_TYPE))
            outcome = self._entry(k0, k1, *self._args, rows, terms, *self._user)
        mark_compiled(self.controller.name)      # this loop is in the on-disk cache now
        return outcome
