"""Open-loop runs of the rig or the cylinder bench: :func:`run_open_loop`.

The valve command and the pad force are given functions of time, evaluated at
each physics step's midpoint; no sensors, no controller.  Used for validation
(tests/test_plant.py) and the numerics study (:mod:`bbw_mj.studies.numerics`);
the closed loop is :func:`bbw_mj.loop.simulate.simulate`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import mujoco
import numpy as np

from bbw_mj.params.testbed import Testbed
from bbw_mj.rig import stepping
from bbw_mj.rig.accessor import Rig
from bbw_mj.rig.plant import HydraulicCylinder
from bbw_mj.rig.spec import build_bench_spec, build_spec


@dataclass
class OpenLoopResult:
    """Samples of an open-loop run (SI): time s, s_k m, v m/s, p1/p2 Pa, Q1/Q2 m³/s."""

    time: np.ndarray
    s_k: np.ndarray
    v_k: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    q1: np.ndarray
    q2: np.ndarray
    valve: np.ndarray
    phi: np.ndarray | None
    loop_gap: np.ndarray | None
    warnings: int
    cavitation_steps: int

    def at(self, t: float) -> dict[str, float]:
        i = int(np.argmin(np.abs(self.time - t)))
        return {"t": float(self.time[i]), "s_k": float(self.s_k[i]), "v_k": float(self.v_k[i]),
                "p1": float(self.p1[i]), "p2": float(self.p2[i])}


#: Default physics step of open-loop runs, s.  Finer than the models' own
#: (closed-loop) step: with the valve closed the oil column rings almost undamped
#: and the scheme's phase error accumulates; 2.5 µs keeps the step-halving change
#: of the pressures below 0.1 bar on the rig's valve-step case (docs/numerics.md).
OPEN_LOOP_STEP = 2.5e-6


def run_open_loop(testbed: Testbed, duration: float, valve: Callable[[float], float],
                  pad_force: Callable[[float], float] | None = None, *,
                  bench: bool = False, timestep: float | None = None,
                  record_every: int = 1, init: Callable | None = None,
                  bench_kwargs: dict | None = None) -> OpenLoopResult:
    """Step the rig (or the bench) for ``duration`` s with U = valve(t) and F_p = pad_force(t).

    ``init(model, data, plant)`` may change the state after the reset to rest.
    Samples are taken after every ``record_every``-th step (and at t = 0).
    Inputs are evaluated at each step's midpoint (zero-order hold over the step).
    ``timestep`` defaults to :data:`OPEN_LOOP_STEP`.
    """
    if timestep is None:
        timestep = OPEN_LOOP_STEP
    if bench:
        spec = build_bench_spec(testbed, timestep=timestep, **(bench_kwargs or {}))
    else:
        spec = build_spec(testbed, timestep=timestep)
    model = spec.compile()
    data = mujoco.MjData(model)
    rig = None if bench else Rig(model, data, testbed)
    plant = HydraulicCylinder(model, testbed) if bench else rig.plant
    if rig is not None:
        physics = rig.physics() if plant.native else None
    else:
        physics = stepping.physics_of(model, data, plant) if plant.native else None
    step = stepping.stepper(physics, plant, data)
    n = int(round(duration / model.opt.timestep))
    m_rec = n // record_every + 1
    rec = {k: np.empty(m_rec) for k in ("time", "s_k", "v_k", "p1", "p2", "q1", "q2", "valve")}
    if not bench:
        rec["phi"] = np.empty(m_rec)
        rec["gap"] = np.empty(m_rec)
    qa, da, aa = plant.qpos_adr, plant.dof_adr, plant.act_adr
    pedal_qpos = None if rig is None else rig.index.pedal_qpos
    adjust = None if init is None else lambda: init(model, data, plant)
    if rig is not None:
        rig.reset_to_rest(adjust)
    else:   # the bench: same keyframe name, no pedal
        mujoco.mj_resetDataKeyframe(model, data, model.key("rest").id)
        plant.state[:] = 0.0
        if adjust is not None:
            adjust()
        stepping.run_forward(physics, plant, data)
    j = 0

    def record():
        rec["time"][j] = data.time
        rec["s_k"][j] = data.qpos[qa]
        rec["v_k"][j] = data.qvel[da]
        rec["p1"][j] = data.act[aa]
        rec["p2"][j] = data.act[aa + 1]
        rec["q1"][j] = plant.q1
        rec["q2"][j] = plant.q2
        rec["valve"][j] = plant.valve_opening
        if rig is not None:
            rec["phi"][j] = data.qpos[pedal_qpos]
            rec["gap"][j] = rig.loop_gap()

    record()
    dt = model.opt.timestep
    for i in range(1, n + 1):
        # Inputs at the step's midpoint: a switch at t_s acts from the first
        # step starting at t_s, free of floating-point jitter in data.time.
        t = (i - 0.5) * dt
        data.ctrl[plant.actuator_id] = valve(t)
        if rig is not None and pad_force is not None:
            rig.apply_pad_force(pad_force(t))
        step(1)
        if i % record_every == 0:
            j += 1
            record()
    warnings = int(sum(w.number for w in data.warning))
    return OpenLoopResult(rec["time"][:j + 1], rec["s_k"][:j + 1], rec["v_k"][:j + 1],
                          rec["p1"][:j + 1], rec["p2"][:j + 1], rec["q1"][:j + 1],
                          rec["q2"][:j + 1], rec["valve"][:j + 1],
                          rec.get("phi", None) if bench is False else None,
                          rec.get("gap", None) if bench is False else None,
                          warnings, plant.cavitation_steps)
