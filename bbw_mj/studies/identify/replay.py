"""A record's inputs replayed through the simulator, open loop: :func:`replay`.

The record's valve command is played by the open-loop controller
(:class:`bbw_mj.controllers.open_loop.OpenLoopValve`, one value per sample, held for the
sample interval, as the rig's real-time computer holds it) and its pad force is the
driver's force on the pad (a linear trace, :class:`bbw_mj.params.scenarios.Scenario`):
the gauge force plus the pad's inertia force m_pad·r2·φ̈ (:func:`driver_force`, φ̈ a
Savitzky–Golay second derivative of the measured pedal angle over
:data:`ACCELERATION_WINDOW` s; the gauge force alone without an angle or travel),
in the compiled closed loop (:func:`bbw_mj.loop.simulate.simulate`) with ideal sensors,
from the record's own initial state (:func:`bbw_mj.studies.identify.initial.initial_state`:
angle, rates and pressures of its first samples, the loop closed at that angle).

The control period is the rig's (``control_period``; default the record's sample
interval): the command the rig held over each control period is the record's last
sample at or before the period's midpoint (:func:`held_command`: a record sampled faster
than the control shows each held value; one sampled slower is held as it was recorded).
The simulated responses are the true channels at the record's sample times (linear
interpolation between the control samples when the two rates differ).

:func:`synthesize` runs a valve program and a force through the same loop with a
sensor configuration and returns the measured channels as record columns (the
test records and ``bbw-mj excite``'s predicted record).
"""

from __future__ import annotations

import numpy as np

from bbw_mj.errors import ParameterError
from bbw_mj.params.scenarios import Scenario
from bbw_mj.params.sensors import SensorConfig
from bbw_mj.params.testbed import Testbed

#: Default physics step of a replay, s: the models' own step (docs/numerics.md).
REPLAY_STEP = 1e-5
#: Length of the Savitzky–Golay window (cubic) of the pad acceleration, s.
ACCELERATION_WINDOW = 2e-3


def driver_force(testbed: Testbed, record, phi: np.ndarray | None = None) -> np.ndarray:
    """The driver's force on the pad, N: the record's gauge force plus m_pad·r2·φ̈, φ the
    measured pedal angle (or ``phi``, rad, e.g. a replay's: its window is 5 samples);
    ``record.drive_force`` when set and ``phi`` is None."""
    from scipy.signal import savgol_filter
    def with_pad_inertia(acc):
        return record.pedal_force + testbed.inertia.pad_mass * testbed.geometry.r2 * acc
    if phi is not None:
        return with_pad_inertia(savgol_filter(phi, 5, 3, deriv=2, delta=record.dt))
    if record.drive_force is not None:
        return record.drive_force
    if "pedal_angle" in record.responses:
        phi = record.responses["pedal_angle"]
    elif "pedal_travel" in record.responses:
        phi = record.responses["pedal_travel"] / testbed.geometry.r2
    else:
        return record.pedal_force
    w = max(5, int(round(ACCELERATION_WINDOW / record.dt)) | 1)
    if w >= phi.size:
        return record.pedal_force
    return with_pad_inertia(savgol_filter(phi, w, 3, deriv=2, delta=record.dt))


def _feel():
    from bbw_mj.feel.profile import load_feel_profile
    return load_feel_profile("conventional")


def held_command(record, control_period: float) -> np.ndarray:
    """The valve command the rig held over each control period k·T … (k + 1)·T up to the
    record's end: the record's last sample at or before the period's midpoint."""
    n = int(np.floor(record.duration / control_period + 1e-9)) + 1
    mid = (np.arange(n) + 0.5) * control_period
    j = np.searchsorted(record.time, mid * (1 + 1e-12), side="right") - 1
    return record.valve_command[np.clip(j, 0, record.time.size - 1)]


def _run(testbed: Testbed, valve: np.ndarray, force_times: np.ndarray, forces: np.ndarray,
         dt: float, duration: float, physics_step: float, sensors: SensorConfig | None,
         start=None):
    from bbw_mj.loop.simulate import simulate
    from bbw_mj.studies.identify.initial import apply_initial_state
    from bbw_mj.controllers.open_loop import SampledProgram
    from bbw_mj.controllers.registry import make_controller
    program = SampledProgram(tuple(np.asarray(valve, float)), sample_time_s=dt)
    scenario = Scenario("record force", float(max(duration, force_times[-1])), "trace",
                        tuple(map(float, force_times)), tuple(map(float, forces)))
    feel = _feel()
    if feel.s_max > testbed.geometry.travel_max:
        raise ParameterError("geometry.travel_max", testbed.geometry.travel_max,
                             f">= {feel.s_max:g} m (the replay's reference feel)")
    period = dt
    ctl = make_controller("open-loop", None, period, program=program)   # the registry's player
    init = None if start is None else (
        lambda model, data, plant: apply_initial_state(model, data, plant, testbed, start))
    return simulate(testbed, feel, scenario, ctl, control_period=period,
                    physics_step=physics_step, sensors=sensors or SensorConfig(),
                    duration=duration, init=init)


def replay(testbed: Testbed, record, physics_step: float = REPLAY_STEP,
           channels=None, control_period: float | None = None,
           start=None) -> dict[str, np.ndarray]:
    """The simulated responses (``channels``, default the record's) at the record's samples,
    from ``start`` (an :class:`~bbw_mj.studies.identify.initial.InitialState`; default the
    record's own, :func:`~bbw_mj.studies.identify.initial.initial_state`)."""
    from bbw_mj.studies.identify.initial import initial_state
    names = tuple(channels or record.responses)
    period = record.dt if control_period is None else control_period
    state = initial_state(testbed, record) if start is None else start
    r = _run(testbed, held_command(record, period), record.time, driver_force(testbed, record),
             period, record.duration, physics_step, None, state)
    n = record.time.size
    out = {}
    same = abs(period - record.dt) <= 1e-9 * period
    t_sim = np.asarray(r.channels["time"], float)
    for name in names:
        sim = np.asarray(r.channels[name], float)
        if same:
            if sim.size < n:       # a shorter run (never expected): pad with the last value
                sim = np.concatenate([sim, np.full(n - sim.size, sim[-1])])
            out[name] = sim[:n]
        else:
            out[name] = np.interp(record.time, t_sim, sim)
    return out


#: Record column → the loop's measured channel (what the rig's sensors give).
MEASURED = {"valve_command": "valve_command", "pedal_force": "pad_force_measured",
            "pedal_angle": "pedal_angle_measured", "piston_position": "piston_position",
            "p1": "p1_measured", "p2": "p2_measured"}


def synthesize(testbed: Testbed, valve: np.ndarray, dt: float, force_times, forces, *,
               sensors: SensorConfig | None = None, physics_step: float = REPLAY_STEP,
               columns=("valve_command", "pedal_force", "pedal_angle", "p1", "p2"),
               start=None) -> dict[str, np.ndarray]:
    """A record's columns from a simulated run of ``valve`` (one U per ``dt`` s) and the
    driver force trace (``force_times`` s, ``forces`` N), measured by ``sensors``, from
    rest or from ``start`` (an :class:`~bbw_mj.studies.identify.initial.InitialState`)."""
    valve = np.asarray(valve, float)
    duration = (valve.size - 1) * dt
    r = _run(testbed, valve, np.asarray(force_times, float), np.asarray(forces, float), dt,
             duration, physics_step, sensors, start)
    n = valve.size
    out = {"time": np.asarray(r.channels["time"], float)[:n]}
    for col in columns:
        out[col] = np.asarray(r.channels[MEASURED[col]], float)[:n]
    return out
