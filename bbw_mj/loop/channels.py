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

#: Channels recorded at every control sample (name → unit).
CHANNELS = {
    "time": "s",
    "driver_force": "N",            # scenario force on the pad
    "pad_force": "N",               # strain gauge, true
    "pad_force_measured": "N",
    "pedal_angle": "rad",
    "pedal_angle_measured": "rad",
    "pedal_travel": "m",            # r2·φ, true
    "travel_feel": "m",             # eq. (1) solution s
    "travel_feel_velocity": "m/s",
    "travel_ref": "m",              # state-variable filtered s
    "travel_ref_velocity": "m/s",
    "travel_ref_acceleration": "m/s^2",
    "travel_ref_jerk": "m/s^3",
    "piston_position_ref": "m",
    "piston_velocity_ref": "m/s",
    "piston_acceleration_ref": "m/s^2",
    "piston_jerk_ref": "m/s^3",
    "piston_position": "m",
    "piston_velocity": "m/s",
    "tracking_error": "m",          # s_kd − s_k, true
    "p1": "Pa",
    "p2": "Pa",
    "p1_measured": "Pa",
    "p2_measured": "Pa",
    "valve_command": "1",
    "valve_command_unsaturated": "1",
    "valve_opening": "1",           # spool position (= command for the ideal valve)
    "flow_1": "m^3/s",
    "flow_2": "m^3/s",
    "piston_force": "N",            # p1·A1 − p2·A2
    "seal_friction": "N",           # eq. (3) in the plant: damping + frictionloss force
    "loop_gap": "m",
    "feel_phase": "1",              # +1 apply, −1 release, 0 stick
}


_PHASE = {"apply": 1.0, "release": -1.0, "stick": 0.0}
