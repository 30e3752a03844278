"""The rig's named quantities on one compiled model: :class:`Rig`.

``Rig(model, data, testbed)`` looks every named part of models/testbed.xml up
once (:class:`RigIndex`) and reads or writes ``data`` in place: the driver's
push on the pad, the seal friction, the loop-closure gap, the reset to the
rest keyframe, a snapshot of the state and the divergence check.  The loop
(:mod:`bbw_mj.loop.simulate`) calls these every control period, so they bind
the fixed MjData arrays at construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import mujoco
import numba
import numpy as np

from bbw_mj.errors import SimulationDiverged
from bbw_mj.jit import jit
from bbw_mj.params.testbed import Testbed
from bbw_mj.rig.native import (EFC_FORCE, EFC_ID, EFC_N, EFC_TYPE, as_pointer, check_layout,
                               efc_addresses, warning_addresses)
from bbw_mj.rig.plant import HydraulicCylinder


@dataclass(frozen=True)
class RigIndex:
    """Addresses of the named parts of a compiled testbed (looked up once)."""

    pedal_qpos: int
    pedal_dof: int
    cylinder_qpos: int
    cylinder_dof: int
    piston_qpos: int
    piston_dof: int
    pad_body: int
    pad_site: int
    rod_eye_site: int
    rod_end_site: int
    rest_key: int
    sensor_pedal_angle: int
    sensor_piston_position: int
    sensor_piston_velocity: int
    sensor_pad_force: int
    cylinder_act: int      #: the first chamber activation (p1 of ``chamber_1``; p2 follows)

    @classmethod
    def of(cls, model: mujoco.MjModel) -> "RigIndex":
        def jnt(name):
            j = model.joint(name)
            return int(j.qposadr[0]), int(j.dofadr[0])

        def sens(name):
            return int(model.sensor(name).adr[0])

        pq, pd = jnt("pedal_hinge")
        cq, cd = jnt("cylinder_pivot")
        sq, sd = jnt("piston_slide")
        return cls(pq, pd, cq, cd, sq, sd,
                   model.body("pad").id, model.site("pedal_pad").id,
                   model.site("rod_eye").id, model.site("rod_end").id,
                   model.key("rest").id,
                   sens("pedal_angle"), sens("piston_position"),
                   sens("piston_velocity"), sens("pad_force"),
                   int(model.actuator_actadr[model.actuator("chamber_1").id]))


_FRICTION_DOF = int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)

#: MuJoCo warnings after which it has reset or clamped the state: a divergence.
_FATAL_WARNINGS = tuple(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQACC,
                                         mujoco.mjtWarning.mjWARN_BADQPOS,
                                         mujoco.mjtWarning.mjWARN_BADQVEL,
                                         mujoco.mjtWarning.mjWARN_BADCTRL))


#: Codes of :func:`state_code` beyond the fatal warnings (0 … len(_FATAL_WARNINGS) − 1).
STATE_OK = -1
STATE_NONFINITE = len(_FATAL_WARNINGS)
STATE_PRESSURE = STATE_NONFINITE + 1
STATE_STROKE = STATE_NONFINITE + 2
STATE_SPEED = STATE_NONFINITE + 3


@jit
def push_pad(xfrc, site_xmat, pad_body, pad_site, force_N):
    """The driver's push ``force_N`` N on the pad, perpendicular to the lever (site x axis)."""
    xfrc[pad_body, 0] = force_N * site_xmat[pad_site, 0]
    xfrc[pad_body, 1] = force_N * site_xmat[pad_site, 3]
    xfrc[pad_body, 2] = force_N * site_xmat[pad_site, 6]


@jit
def seal_friction_force(efc, qfrc_damper, dof):
    """Seal friction on the piston along +s_k in the last step, N (eq. 3 in the plant):
    joint damping plus the frictionloss constraint force of ``dof`` (efc rows read
    through the addresses of :func:`bbw_mj.rig.native.efc_addresses`)."""
    force = qfrc_damper[dof]
    n = numba.carray(as_pointer(efc[EFC_N]), (1,), np.int32)[0]
    if n > 0:
        heads = numba.carray(as_pointer(efc[EFC_TYPE]), (1,), np.uint64)
        types = numba.carray(as_pointer(heads[0]), (n,), np.int32)
        heads = numba.carray(as_pointer(efc[EFC_ID]), (1,), np.uint64)
        ids = numba.carray(as_pointer(heads[0]), (n,), np.int32)
        heads = numba.carray(as_pointer(efc[EFC_FORCE]), (1,), np.uint64)
        forces = numba.carray(as_pointer(heads[0]), (n,), np.float64)
        for i in range(n):
            if types[i] == _FRICTION_DOF and ids[i] == dof:
                force += forces[i]
    return force


@jit
def gap_between(site_xpos, a, b):
    """Distance between sites a and b, m."""
    dx = site_xpos[a, 0] - site_xpos[b, 0]
    dy = site_xpos[a, 1] - site_xpos[b, 1]
    dz = site_xpos[a, 2] - site_xpos[b, 2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@jit
def state_code(warnings, act, qpos, qvel, a, sq, sd, p_max, s_hi):
    """STATE_OK, or why the state is not physical: the index of a fatal MuJoCo warning
    whose counter (``warnings``: int32 addresses) is set, STATE_NONFINITE,
    STATE_PRESSURE (above p_max Pa), STATE_STROKE (beyond the stroke ± 1 mm) or
    STATE_SPEED (above 100 m/s)."""
    for i in range(warnings.shape[0]):
        if numba.carray(as_pointer(warnings[i]), (1,), np.int32)[0]:
            return i
    p1, p2 = act[a], act[a + 1]
    s, v = qpos[sq], qvel[sd]
    # A sum is finite only if every term is (an overflow to inf is a divergence too).
    # The other coordinates need no check: MuJoCo resets a non-finite qpos or qvel
    # and raises one of the warnings.
    if not math.isfinite(p1 + p2 + s + v):
        return STATE_NONFINITE
    if p1 > p_max or p2 > p_max:
        return STATE_PRESSURE
    if not (-1e-3 <= s <= s_hi):
        return STATE_STROKE
    if abs(v) > 100.0:
        return STATE_SPEED
    return STATE_OK


def physical_pressure_limit(testbed: Testbed) -> float:
    """Highest chamber pressure of a physical state, Pa: 10 × max(p_S, 1 MPa)."""
    return 10.0 * max(testbed.fluid.p_supply, 1e6)


class Rig:
    """Named quantities of a testbed compiled into ``model`` and stepped in ``data``.

    ``testbed`` is the one the model was built from (``bbw_mj.rig.spec.build_spec``);
    it sets the bounds of :meth:`check_state` and the hydraulic plant :attr:`plant`
    (``plant``, if given, must be a :class:`HydraulicCylinder` of ``model``).
    Step the rig through :meth:`step_period` / :meth:`forward` /
    :meth:`reset_to_rest` (or :mod:`bbw_mj.rig.stepping` on :meth:`physics`):
    they run the hydraulics between MuJoCo's stages.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, testbed: Testbed,
                 plant: HydraulicCylinder | None = None):
        self.model, self.data, self.testbed = model, data, testbed
        self.plant = plant if plant is not None else HydraulicCylinder(model, testbed)
        self.index = idx = RigIndex.of(model)
        check_layout(model, data)
        # Views of MjData arrays that never move (the efc_* arrays do: not bound).
        self._qpos, self._qvel, self._act = data.qpos, data.qvel, data.act
        self._xfrc, self._site_xmat, self._site_xpos = (data.xfrc_applied, data.site_xmat,
                                                        data.site_xpos)
        self._qfrc_damper = data.qfrc_damper
        #: Addresses of the counters of the warnings MuJoCo raises when it resets the
        #: state (uint64, for :func:`state_code`).
        self.warning_addresses = warning_addresses(model, data, _FATAL_WARNINGS)
        #: Where mjData keeps its constraint rows (:func:`bbw_mj.rig.native.efc_addresses`).
        self.efc = efc_addresses(model, data)
        self._physics = None
        self._stepper = None
        self._pad_body, self._pad_site = idx.pad_body, idx.pad_site
        self._eye, self._end = idx.rod_eye_site, idx.rod_end_site
        self._sq, self._sd, self._a = idx.piston_qpos, idx.piston_dof, idx.cylinder_act
        self._pq = idx.pedal_qpos
        #: Bounds of a physical state: pressures ≤ p_max Pa, s_k within the
        #: stroke ± 1 mm, |ṡ_k| ≤ 100 m/s.
        self.p_max = physical_pressure_limit(testbed)
        self._s_hi = testbed.cylinder.stroke + 1e-3

    def reset_to_rest(self, init: Callable[[], object] | None = None) -> None:
        """Reset to the rest keyframe, the plant's last-step values to zero, and
        recompute derived quantities (:meth:`forward`).

        ``init()``, if given, may change the state between the two.
        """
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.index.rest_key)
        self.plant.state[:] = 0.0
        if init is not None:
            init()
        self.forward()

    def forward(self) -> None:
        """MuJoCo's ``mj_forward`` with the hydraulics: the piston force of the state now
        in its actuator (the plant's values of this evaluation kept), nothing advanced."""
        from bbw_mj.rig import stepping
        stepping.run_forward(self.physics() if self.plant.native else None, self.plant,
                             self.data)

    def step_period(self, n_steps: int) -> None:
        """``n_steps`` (≥ 1) physics steps with the hydraulics, MuJoCo's sensors computed in
        the last one only (:func:`bbw_mj.rig.stepping.stepper`)."""
        if self._stepper is None:
            from bbw_mj.rig import stepping
            self._stepper = stepping.stepper(self.physics() if self.plant.native else None,
                                             self.plant, self.data)
        self._stepper(n_steps)

    def apply_pad_force(self, force_N: float) -> None:
        """Push the pad with ``force_N`` perpendicular to the lever (site x axis)."""
        push_pad(self._xfrc, self._site_xmat, self._pad_body, self._pad_site, force_N)

    def seal_friction(self) -> float:
        """Seal friction on the piston along +s_k in the last step, N (eq. 3 in the plant):
        joint damping (viscous a_f·ṡ) plus the frictionloss constraint force (Coulomb, sticking)."""
        return seal_friction_force(self.efc, self._qfrc_damper, self._sd)

    def physics(self) -> tuple:
        """The handle of :mod:`bbw_mj.rig.stepping` for this model, data and plant (built
        once; the loop passes it through unopened).  Only for a plant the compiled
        hydraulic step serves (``plant.native``)."""
        if self._physics is None:
            if not self.plant.native:
                from bbw_mj.rig.plant import PlantConfigError
                raise PlantConfigError(
                    "the compiled physics serve the constant bulk modulus with numba "
                    "(BBW_MJ_NATIVE not 0); step this rig with Rig.step_period")
            from bbw_mj.rig import stepping
            self._physics = stepping.physics_of(self.model, self.data, self.plant,
                                                self.warning_addresses, self.efc,
                                                self.p_max, self._s_hi)
        return self._physics

    def loop_gap(self) -> float:
        """Distance between rod eye and rod end, m (the loop-closure residual)."""
        return gap_between(self._site_xpos, self._eye, self._end)

    def state(self) -> dict[str, float]:
        """Piston position s_k m and velocity v_k m/s, chamber pressures p1, p2 Pa, pedal angle rad."""
        a = self._a
        return {"s_k": float(self._qpos[self._sq]), "v_k": float(self._qvel[self._sd]),
                "p1": float(self._act[a]), "p2": float(self._act[a + 1]),
                "pedal_angle": float(self._qpos[self._pq])}

    def check_state(self, t: float) -> None:
        """Raise :class:`SimulationDiverged` at time ``t`` s on a non-finite or
        non-physical state, or after MuJoCo reset the state."""
        code = state_code(self.warning_addresses, self._act, self._qpos, self._qvel, self._a,
                          self._sq, self._sd, self.p_max, self._s_hi)
        if code != STATE_OK:
            raise self.divergence(t, code)

    def divergence(self, t: float, code: int) -> SimulationDiverged:
        """The :class:`SimulationDiverged` of a :func:`state_code` at time ``t`` s."""
        if code < len(_FATAL_WARNINGS):
            what = f"MuJoCo {mujoco.mjtWarning(_FATAL_WARNINGS[code]).name} (it reset the state)"
        elif code == STATE_NONFINITE:
            what = "non-finite state"
        elif code == STATE_PRESSURE:
            what = f"chamber pressure above {self.p_max / 1e5:g} bar"
        elif code == STATE_STROKE:
            what = "piston more than 1 mm beyond its end stops"
        else:
            what = "piston speed above 100 m/s"
        return SimulationDiverged(t, what, self.state())
