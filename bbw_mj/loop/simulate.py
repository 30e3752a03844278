"""The simulation loop: physics steps, sampled sensors, held valve command, sinks.

The loop owns timing.  The control period is a whole multiple of the physics
step (checked).  At each sample t_k = k·T it reads the sensors, runs the
reference generator and the controller exactly once, holds the valve command
for the next T (zero-order hold, as on the rig's real-time computer), and
pushes the driver's force (perpendicular to the lever, the scenario's value at
the period's midpoint) onto ``pedal_pad``.  Every sample is recorded into arrays and handed
to the injected sinks (MCAP writer, progress bar).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from time import perf_counter
from typing import Protocol, Sequence

import mujoco
import numpy as np

from bbw_mj.errors import ParameterError, SimulationDiverged
from bbw_mj.feel.reference import ReferenceGenerator
from bbw_mj.loop.channels import _PHASE, CHANNELS
from bbw_mj.loop.timing import LoopTiming
from bbw_mj.params.scenarios import Scenario
from bbw_mj.params.sensors import SensorConfig
from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.kinematics import LeverKinematics
from bbw_mj.rig.accessor import RigIndex, loop_gap, seal_friction_force
from bbw_mj.rig.plant import HydraulicCylinder, hydraulics_installed
from bbw_mj.rig.sensors import Sensors
from bbw_mj.rig.spec import build_spec


class Sink(Protocol):
    """Receives the run as it happens (e.g. the MCAP writer, a progress bar)."""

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


def simulate(testbed: Testbed, profile, scenario: Scenario, controller, *,
             control_period: float = 1e-4, physics_step: float | None = None,
             sensors: SensorConfig | None = None, duration: float | None = None,
             sinks: Sequence[Sink] = (), reference_filter: dict | None = None,
             controller_testbed: Testbed | None = None, init=None,
             record: bool = True) -> SimResult:
    """Run one closed-loop case; return every channel at the control rate.

    ``controller`` is an object of the protocol in ``controllers.base``, built
    for ``control_period``; the reference generator uses the controller's own
    model (``controller_testbed``, default ``controller.model`` or the plant).
    ``init(model, data, plant)`` may change the state after the reset to rest
    (tests start from an offset).  ``record=False`` keeps no arrays (memory flat
    in the run's length: the sinks and the online metrics see every sample).  Raises :class:`SimulationDiverged` (after
    finishing the sinks) when the state becomes non-finite or non-physical.
    """
    if profile.s_max > testbed.geometry.travel_max + 1e-12:
        raise ParameterError("feel.s_max", profile.s_max,
                             f"<= travel_max = {testbed.geometry.travel_max:g} m of testbed "
                             f"'{testbed.name}'", f"profile '{profile.name}' needs more travel "
                             "than the testbed serves")
    spec = build_spec(testbed, timestep=physics_step)
    model = spec.compile()
    timing = LoopTiming(model.opt.timestep, control_period)
    if abs(getattr(controller, "period", control_period) - control_period) > 1e-12:
        raise ParameterError("control_period", control_period,
                             f"the controller's period {controller.period:g} s",
                             "controller built for another period")
    data = mujoco.MjData(model)
    idx = RigIndex.of(model)
    plant = HydraulicCylinder(model, testbed)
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
    from bbw_mj.loop.metrics import MetricsSink
    metrics_sink = MetricsSink(profile)
    sinks = [metrics_sink, *sinks]
    # One row per sample, channels in CHANNELS order (split into arrays at the end).
    rows = np.empty((n_samples if record else 0, len(CHANNELS)))
    terms: dict[str, np.ndarray] = {}
    info = {"testbed": testbed.name, "scenario": scenario.name, "controller": controller.name,
            "control_period": control_period, "physics_step": dt, "samples": n_samples,
            "duration": (n_samples - 1) * control_period}
    for sink in sinks:
        sink.start(info)

    pad_body, pad_site = idx.pad_body, idx.pad_site
    xfrc = data.xfrc_applied
    site_xmat = data.site_xmat
    qa, da, aa = plant.qpos_adr, plant.dof_adr, plant.act_adr
    gauge = idx.sensor_pad_force
    status, message = "ok", ""
    k = 0
    half_period = 0.5 * control_period
    wall_physics, wall_start = 0.0, perf_counter()
    try:
        with hydraulics_installed(plant, data=data):
            mujoco.mj_resetDataKeyframe(model, data, idx.rest_key)
            if init is not None:
                init(model, data, plant)
            mujoco.mj_forward(model, data)
            refgen.reset(0.0)
            for k in range(n_samples):
                t = k * control_period
                phi = data.qpos[idx.pedal_qpos]
                p1, p2 = data.act[aa], data.act[aa + 1]
                gauge_force = -data.sensordata[gauge]
                meas = sens.sample(t, phi, p1, p2, gauge_force)
                ref = refgen.step(meas.pad_force)
                if k == 0:
                    controller.reset(meas, ref)
                cmd = controller.update(meas, ref)
                if not math.isfinite(cmd.valve):
                    raise SimulationDiverged(t, f"non-finite valve command {cmd.valve!r} from "
                                             f"controller '{controller.name}'",
                                             _state(data, plant))
                data.ctrl[plant.actuator_id] = cmd.valve
                s_k = data.qpos[qa]
                row = (t, scenario.force_at(t), gauge_force, meas.pad_force, phi,
                       meas.pedal_angle, r2 * phi, ref.travel, ref.travel_velocity,
                       *ref.travel_f, *ref.piston, s_k, data.qvel[da], ref.piston[0] - s_k,
                       p1, p2, meas.p1, meas.p2, cmd.valve, cmd.valve_unsaturated,
                       plant.valve_opening if k else 0.0, plant.q1, plant.q2,
                       p1 * A1 - p2 * A2, seal_friction_force(data, da), loop_gap(data, idx),
                       _PHASE[ref.phase])
                if record:
                    rows[k] = row
                    for name, value in cmd.terms.items():
                        arr = terms.get(name)
                        if arr is None:
                            arr = terms[name] = np.full(n_samples, np.nan)
                        arr[k] = value
                values = dict(zip(CHANNELS, map(float, row)))
                for sink in sinks:
                    sink.sample(k, values, cmd.terms)
                if k == n_samples - 1:
                    break
                # The driver's force at the period's midpoint, held over the period
                # (midpoint rule: O(T²·F̈) ≈ 1e-3 N on fast-apply), perpendicular
                # to the lever; then all physics steps of the period in one call.
                f = scenario.force_at(t + half_period)
                m = site_xmat[pad_site]
                xfrc[pad_body, 0] = f * m[0]
                xfrc[pad_body, 1] = f * m[3]
                xfrc[pad_body, 2] = f * m[6]
                w0 = perf_counter()
                mujoco.mj_step(model, data, nstep=n_sub)
                wall_physics += perf_counter() - w0
                _check_state(data, plant, testbed, t + control_period)
    except SimulationDiverged as err:
        status, message = "diverged", str(err)
        raise
    except KeyboardInterrupt:
        status, message = "interrupted", f"interrupted at t = {k * control_period:.6f} s"
        raise
    except Exception as err:  # noqa: BLE001 - the sinks must close on any error
        status, message = "error", f"{type(err).__name__}: {err}"
        raise
    finally:
        for sink in sinks:
            sink.finish(status, message)
    warnings = {mujoco.mjtWarning(i).name: int(w.number)
                for i, w in enumerate(data.warning) if w.number}
    info["status"] = status
    # Wall-clock profile of the run (not logged: logs hold only simulation results).
    info["wall_s"] = perf_counter() - wall_start
    info["wall_physics_s"] = wall_physics      #: inside mj_step (MuJoCo + hydraulics)
    # A run that stopped early (divergence) raised above; here every row is filled.
    ch = {name: rows[:, i].copy() for i, name in enumerate(CHANNELS)} if record else {}
    return SimResult(ch, terms, timing, warnings, plant.cavitation_steps, info,
                     metrics_sink.metrics(warnings, plant.cavitation_steps), profile)


#: MuJoCo warnings after which it has reset or clamped the state: a divergence.
_FATAL_WARNINGS = tuple(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQACC,
                                         mujoco.mjtWarning.mjWARN_BADQPOS,
                                         mujoco.mjtWarning.mjWARN_BADQVEL,
                                         mujoco.mjtWarning.mjWARN_BADCTRL))


def _state(data, plant: HydraulicCylinder) -> dict[str, float]:
    a = plant.act_adr
    return {"s_k": float(data.qpos[plant.qpos_adr]), "v_k": float(data.qvel[plant.dof_adr]),
            "p1": float(data.act[a]), "p2": float(data.act[a + 1]),
            "pedal_angle": float(data.qpos[0])}


def _check_state(data, plant: HydraulicCylinder, testbed: Testbed, t: float) -> None:
    """Raise SimulationDiverged on a non-finite or non-physical state, or a MuJoCo reset."""
    warning = data.warning
    for w in _FATAL_WARNINGS:
        if warning[w].number:
            raise SimulationDiverged(t, f"MuJoCo {mujoco.mjtWarning(w).name} (it reset the "
                                     f"state)", _state(data, plant))
    a = plant.act_adr
    p1, p2 = data.act[a], data.act[a + 1]
    s, v = data.qpos[plant.qpos_adr], data.qvel[plant.dof_adr]
    # A sum is finite only if every term is (an overflow to inf is a divergence too).
    # The other coordinates need no check: MuJoCo resets a non-finite qpos or qvel
    # and raises one of the warnings above.
    finite = math.isfinite(p1 + p2 + s + v)
    p_max = 10.0 * max(testbed.fluid.p_supply, 1e6)
    if finite and p1 <= p_max and p2 <= p_max and -1e-3 <= s <= testbed.cylinder.stroke + 1e-3 \
            and abs(v) <= 100.0:
        return
    if not finite:
        what = "non-finite state"
    elif p1 > p_max or p2 > p_max:
        what = f"chamber pressure above {p_max / 1e5:g} bar"
    elif not -1e-3 <= s <= testbed.cylinder.stroke + 1e-3:
        what = "piston more than 1 mm beyond its end stops"
    else:
        what = "piston speed above 100 m/s"
    raise SimulationDiverged(t, what, _state(data, plant))
