"""The channel table: every quantity the loop records at each control sample.

:data:`CHANNELS` (name → SI unit) is the one list of channels: its order is the
order of a result's arrays (``SimResult.channels``) and of the fields of the
MCAP ``/sample`` message, whose schema :mod:`bbw_mj.logs.mcap` generates from
it.  The loop (:mod:`bbw_mj.loop.simulate`) fills each sample as a dict keyed
by channel name; :data:`row_of` takes it to a tuple in table order and
:func:`check_sample` checks its names and their order once per run.
"""

from __future__ import annotations

import operator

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

#: The channel names in table order.
CHANNEL_NAMES = tuple(CHANNELS)

#: Column of each channel in a row of samples (compiled code writes rows by these).
COLUMN = {name: i for i, name in enumerate(CHANNELS)}

#: ``row_of(sample)``: the sample's values as a tuple in table order (by name).
row_of = operator.itemgetter(*CHANNELS)

#: Value of the ``feel_phase`` channel for each phase of the feel solution.
FEEL_PHASE = {"apply": 1.0, "release": -1.0, "stick": 0.0}


def check_sample(sample: dict) -> None:
    """Raise ValueError unless ``sample`` has exactly the channels of the table, in its order."""
    if tuple(sample) == CHANNEL_NAMES:
        return
    missing = [n for n in CHANNEL_NAMES if n not in sample]
    extra = [n for n in sample if n not in CHANNELS]
    raise ValueError(f"loop sample does not match CHANNELS: missing {missing}, extra {extra}"
                     + ("" if missing or extra else ", order differs"))
