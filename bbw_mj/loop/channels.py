"""The channel table: every quantity the loop records at each control sample, declared once.

Each line of :data:`CHANNEL_TABLE` is one channel: its name, SI unit, the group of
the MCAP log that carries it (a nested message of ``/sample``; None: top level)
and its value, an expression of the sample's quantities ``q`` (a record of
:data:`bbw_mj.loop.compiled.SAMPLE`) and the loop's constants ``c``
(:data:`bbw_mj.loop.compiled.LOOP_PARAMS`); no value means ``q.<name>``.
Everything else follows from the table:

* :data:`CHANNELS` (name → unit, in table order: the order of a result's arrays),
  with ``CHANNELS.groups`` (group → its channels), from which
  :mod:`bbw_mj.logs.mcap` writes the ``/sample`` schema;
* :data:`ROW`, the record dtype of one sample's row (one float64 field per channel);
* :func:`write_row`, the compiled function that fills a row from ``q`` and ``c``
  (generated from the table's values), which both paths of the loop call.
"""

from __future__ import annotations

import numpy as np

from bbw_mj.jit import jit

#: (name, unit, log group, value); value None: the sample quantity of the same name.
CHANNEL_TABLE = (
    ("time", "s", None, None),
    ("driver_force", "N", "/driver", None),                  # scenario force on the pad
    ("pad_force", "N", "/driver", None),                     # strain gauge, true
    ("pad_force_measured", "N", "/driver", None),
    ("pedal_angle", "rad", "/pedal", None),
    ("pedal_angle_measured", "rad", "/pedal", None),
    ("pedal_travel", "m", "/pedal", "c.r2 * q.pedal_angle"),  # r2·φ, true
    ("travel_feel", "m", "/feel", None),                     # eq. (1) solution s
    ("travel_feel_velocity", "m/s", "/feel", None),
    ("travel_ref", "m", "/feel", None),                      # state-variable filtered s
    ("travel_ref_velocity", "m/s", "/feel", None),
    ("travel_ref_acceleration", "m/s^2", "/feel", None),
    ("travel_ref_jerk", "m/s^3", "/feel", None),
    ("piston_position_ref", "m", "/piston", None),
    ("piston_velocity_ref", "m/s", "/piston", None),
    ("piston_acceleration_ref", "m/s^2", "/piston", None),
    ("piston_jerk_ref", "m/s^3", "/piston", None),
    ("piston_position", "m", "/piston", None),
    ("piston_velocity", "m/s", "/piston", None),
    ("tracking_error", "m", "/piston", "q.piston_position_ref - q.piston_position"),  # true
    ("p1", "Pa", "/hydraulics", None),
    ("p2", "Pa", "/hydraulics", None),
    ("p1_measured", "Pa", "/hydraulics", None),
    ("p2_measured", "Pa", "/hydraulics", None),
    ("valve_command", "1", "/valve", None),
    ("valve_command_unsaturated", "1", "/valve", None),
    ("valve_opening", "1", "/valve", None),   # spool position (= command for the ideal valve)
    ("flow_1", "m^3/s", "/hydraulics", None),
    ("flow_2", "m^3/s", "/hydraulics", None),
    ("piston_force", "N", "/hydraulics", "q.p1 * c.A1 - q.p2 * c.A2"),  # p1·A1 − p2·A2
    ("seal_friction", "N", "/hydraulics", None),  # eq. (3) in the plant: damping + frictionloss
    ("loop_gap", "m", "/diagnostics", None),
    ("feel_phase", "1", "/feel", None),           # +1 apply, −1 release, 0 stick
)


class ChannelTable(dict):
    """Channel name → SI unit in table order; :attr:`groups`: log group → channel names
    (groups in order of their first channel, each group's channels in table order)."""

    def __init__(self, table):
        super().__init__((name, unit) for name, unit, _, _ in table)
        groups: dict[str, list[str]] = {}
        for name, _, group, _ in table:
            if group is not None:
                groups.setdefault(group, []).append(name)
        self.groups = {group: tuple(names) for group, names in groups.items()}


#: Channels recorded at every control sample (name → unit), with ``.groups``.
CHANNELS = ChannelTable(CHANNEL_TABLE)

#: The channel names in table order.
CHANNEL_NAMES = tuple(CHANNELS)

#: Column of each channel in a row of samples viewed as float64 columns.
COLUMN = {name: i for i, name in enumerate(CHANNELS)}

#: One sample's row: a float64 field per channel, in table order (packed, so that an array
#: of rows views as a 2-D float64 array with the columns of :data:`COLUMN`).
ROW = np.dtype([(name, np.float64) for name in CHANNELS])


def _write_row_source(table) -> str:
    lines = ["def write_row(row, q, c):",
             '    """Fill ``row`` (a :data:`ROW` record) from the sample ``q`` and constants ``c``."""']
    lines += [f"    row.{name} = {value or 'q.' + name}" for name, _, _, value in table]
    return "\n".join(lines) + "\n"


def _compiled_row_writer(table):
    """:func:`write_row` for ``table``, compiled (its source generated from the values and
    attributed to this file, so that it is cached on disk like the package's functions)."""
    namespace: dict = {}
    exec(compile(_write_row_source(table), __file__, "exec"), namespace)  # noqa: S102
    fn = namespace["write_row"]
    fn.__module__ = __name__
    fn.__qualname__ = "write_row"
    return jit(fn)


#: ``write_row(row, q, c)``: every channel's value into ``row`` (compiled).
write_row = _compiled_row_writer(CHANNEL_TABLE)
