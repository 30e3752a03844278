"""The layout of the hydraulic plant's arrays, shared by the Python and the compiled step
(:mod:`bbw_mj.rig.plant`, :mod:`bbw_mj.rig.plant_native`) and the loop that reads them.
Kept apart from both so that reading it loads neither."""

from __future__ import annotations

#: Columns of :attr:`bbw_mj.rig.plant.HydraulicCylinder.state`, the plant's last-step
#: values: force N, valve flows q1, q2 m³/s, leakage 1 → 2 m³/s, valve opening, and
#: the count of steps that ended at the cavitation floor (a float64 count).
STATE_FIELDS = ("force", "q1", "q2", "q_leak", "valve_opening", "cavitation_steps")
S_FORCE, S_Q1, S_Q2, S_Q_LEAK, S_OPENING, S_CAVITATION = range(len(STATE_FIELDS))

#: Number of constant arguments of hydraulic_step (hydraulics.step_constants).
N_CONSTANTS = 26

#: Slots of :attr:`bbw_mj.rig.plant.HydraulicCylinder.indices` (int64): the ctrl of the
#: valve command U and of the piston force, the first chamber activation (p1; p2, x,
#: ẋ follow), the piston's qpos and dof, and 1 with the spool's two states, else 0.
H_VALVE, H_FORCE, H_ACT, H_QPOS, H_DOF, H_SPOOL, N_INDICES = range(7)
