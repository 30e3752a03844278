"""The rig as a plant stepped from outside: inputs held over a step, outputs after it.

:class:`PlantStepper` is the testbed without sensors noise, reference or controller: a
caller (the FMU of :mod:`bbw_mj.runs.fmu_slave`, a hardware-in-the-loop bench) sets the
valve command U [1] and the driver's force on the pad F [N], both held over one
communication step, and reads the outputs at its end.  It runs what the closed loop
runs between two control samples (:func:`bbw_mj.loop.compiled.run_samples`): U into
the cylinder actuator's ``ctrl``, the push on the pad perpendicular to the lever as it
stands at the step's start (:func:`bbw_mj.rig.accessor.push_pad`), the physics steps
with the hydraulics between MuJoCo's ``mj_step1`` and ``mj_step2``
(:meth:`bbw_mj.rig.accessor.Rig.step_period`), and the state check
(:func:`bbw_mj.rig.accessor.state_code`), so a run fed the loop's commands and forces
gives the loop's trajectory.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from bbw_mj.errors import ParameterError
from bbw_mj.loop.timing import substeps_per_period
from bbw_mj.params.testbed import Testbed
from bbw_mj.rig.accessor import STATE_OK, Rig, state_code
from bbw_mj.rig.mj_warnings import collected_warnings
from bbw_mj.rig.spec import build_spec

#: The outputs of :meth:`PlantStepper.outputs`, with their SI units.
OUTPUTS = {"pedal_angle": "rad", "pedal_travel": "m", "piston_position": "m",
           "piston_velocity": "m/s", "p1": "Pa", "p2": "Pa", "pad_force": "N",
           "valve_opening": "1"}


class PlantStepper:
    """The testbed's rig, advanced by communication steps of held inputs.

    ``physics_step`` s (default: the model's) must divide each communication step into
    whole steps.  Use as a context manager, or call :meth:`close`: MuJoCo's warnings
    are collected for the stepper from construction to close.
    """

    def __init__(self, testbed: Testbed, physics_step: float | None = None):
        self.testbed = testbed
        self.model = build_spec(testbed, timestep=physics_step).compile()
        self.physics_step = float(self.model.opt.timestep)
        self.data = mujoco.MjData(self.model)
        self.rig = Rig(self.model, self.data, testbed)
        self.plant = self.rig.plant
        self._messages: list[str] = []
        self._warnings = collected_warnings(self._messages)
        self._warnings.__enter__()
        self.time = 0.0
        self.physics_steps = 0
        self.reset()

    # -- life cycle -------------------------------------------------------------------
    def reset(self, init=None) -> None:
        """Back to the rest keyframe at time 0; ``init(model, data, plant)`` may change the
        state before MuJoCo's derived quantities are computed (an initial state)."""
        self.rig.reset_to_rest(None if init is None else
                               lambda: init(self.model, self.data, self.plant))
        self.time, self.physics_steps = 0.0, 0

    def close(self) -> None:
        """Stop collecting MuJoCo's warnings; no step after (idempotent)."""
        if self._warnings is not None:
            self._warnings.__exit__(None, None, None)
            self._warnings = None

    def __enter__(self) -> "PlantStepper":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- stepping ---------------------------------------------------------------------
    def step(self, valve_command: float, driver_force: float, duration: float) -> None:
        """Advance ``duration`` s (a whole number of physics steps) with U =
        ``valve_command`` (in [−1, 1]) and the pad pushed with ``driver_force`` N, both
        held.  A bad input is a ParameterError (nothing is stepped); a non-physical state
        a SimulationDiverged with the time and the state."""
        if self._warnings is None:
            raise ParameterError("plant", "closed", "an open plant", "step after close")
        try:
            substeps = substeps_per_period(duration, self.physics_step)
        except ParameterError as err:
            raise ParameterError("communication step", duration,
                                 f"a whole multiple of the physics step {self.physics_step:g} s",
                                 err.reason) from None
        if not (math.isfinite(valve_command) and -1.0 <= valve_command <= 1.0):
            raise ParameterError("valve_command", valve_command, "-1 <= U <= 1 (finite)")
        if not (math.isfinite(driver_force) and abs(driver_force) <= 1e5):
            raise ParameterError("driver_force", driver_force, "|F| <= 1e5 N (finite)")
        rig, data = self.rig, self.data
        data.ctrl[self.plant.actuator_id] = valve_command
        rig.apply_pad_force(driver_force)
        rig.step_period(substeps)
        self.physics_steps += substeps
        self.time = self.physics_steps * self.physics_step
        code = state_code(rig.warning_addresses, data.act, data.qpos, data.qvel,
                          self.plant.act_adr, self.plant.qpos_adr, self.plant.dof_adr,
                          rig.p_max, self.testbed.cylinder.stroke + 1e-3)
        if code != STATE_OK:
            raise rig.divergence(self.time, code)

    def outputs(self) -> dict[str, float]:
        """The outputs (:data:`OUTPUTS`, SI) at the current time: the true pedal angle
        and travel, piston position and velocity, chamber pressures, the pad's force gauge
        and the valve spool's opening (the command itself with an ideal valve)."""
        d, p, idx = self.data, self.plant, self.rig.index
        phi = float(d.qpos[idx.pedal_qpos])
        opening = float(p.valve_opening) if self.physics_steps else 0.0
        return {"pedal_angle": phi, "pedal_travel": self.testbed.geometry.r2 * phi,
                "piston_position": float(d.qpos[p.qpos_adr]),
                "piston_velocity": float(d.qvel[p.dof_adr]),
                "p1": float(d.act[p.act_adr]), "p2": float(d.act[p.act_adr + 1]),
                "pad_force": float(-d.sensordata[idx.sensor_pad_force]),
                "valve_opening": opening}


__all__ = ["OUTPUTS", "PlantStepper"]
