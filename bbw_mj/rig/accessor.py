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

from bbw_mj.errors import SimulationDiverged
from bbw_mj.params.testbed import Testbed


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
    cylinder_act: int      #: first activation of actuator ``cylinder`` (p1; p2 follows)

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
                   int(model.actuator_actadr[model.actuator("cylinder").id]))


_FRICTION_DOF = int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)

#: MuJoCo warnings after which it has reset or clamped the state: a divergence.
_FATAL_WARNINGS = tuple(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQACC,
                                         mujoco.mjtWarning.mjWARN_BADQPOS,
                                         mujoco.mjtWarning.mjWARN_BADQVEL,
                                         mujoco.mjtWarning.mjWARN_BADCTRL))


class Rig:
    """Named quantities of a testbed compiled into ``model`` and stepped in ``data``.

    ``testbed`` is the one the model was built from (``bbw_mj.rig.spec.build_spec``);
    it sets the bounds of :meth:`check_state`.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, testbed: Testbed):
        self.model, self.data, self.testbed = model, data, testbed
        self.index = idx = RigIndex.of(model)
        # Views of MjData arrays that never move (the efc_* arrays do: not bound).
        self._qpos, self._qvel, self._act = data.qpos, data.qvel, data.act
        self._xfrc, self._site_xmat, self._site_xpos = (data.xfrc_applied, data.site_xmat,
                                                        data.site_xpos)
        self._qfrc_damper = data.qfrc_damper
        # The warning counters MuJoCo raises when it resets the state (live views).
        self._fatal = tuple((w, data.warning[w]) for w in _FATAL_WARNINGS)
        self._pad_body, self._pad_site = idx.pad_body, idx.pad_site
        self._eye, self._end = idx.rod_eye_site, idx.rod_end_site
        self._sq, self._sd, self._a = idx.piston_qpos, idx.piston_dof, idx.cylinder_act
        self._pq = idx.pedal_qpos
        #: Bounds of a physical state: pressures ≤ p_max Pa, s_k within the
        #: stroke ± 1 mm, |ṡ_k| ≤ 100 m/s.
        self.p_max = 10.0 * max(testbed.fluid.p_supply, 1e6)
        self._s_hi = testbed.cylinder.stroke + 1e-3

    def reset_to_rest(self, init: Callable[[], object] | None = None) -> None:
        """Reset to the rest keyframe and recompute derived quantities.

        ``init()``, if given, may change the state between the two.
        """
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.index.rest_key)
        if init is not None:
            init()
        mujoco.mj_forward(self.model, self.data)

    def apply_pad_force(self, force_N: float) -> None:
        """Push the pad with ``force_N`` perpendicular to the lever (site x axis)."""
        m = self._site_xmat[self._pad_site]
        xfrc, b = self._xfrc, self._pad_body
        xfrc[b, 0] = force_N * m[0]
        xfrc[b, 1] = force_N * m[3]
        xfrc[b, 2] = force_N * m[6]

    def seal_friction(self) -> float:
        """Seal friction on the piston along +s_k in the last step, N (eq. 3 in the plant):
        joint damping (viscous a_f·ṡ) plus the frictionloss constraint force (Coulomb, sticking)."""
        dof = self._sd
        force = float(self._qfrc_damper[dof])
        data = self.data
        n = data.nefc
        if n:        # a handful of rows: plain Python beats numpy masks here
            types, ids = data.efc_type[:n].tolist(), data.efc_id[:n].tolist()
            forces = data.efc_force[:n].tolist()
            for ty, i, f in zip(types, ids, forces):
                if ty == _FRICTION_DOF and i == dof:
                    force += f
        return force

    def loop_gap(self) -> float:
        """Distance between rod eye and rod end, m (the loop-closure residual)."""
        xpos = self._site_xpos
        return math.dist(xpos[self._eye].tolist(), xpos[self._end].tolist())

    def state(self) -> dict[str, float]:
        """Piston position s_k m and velocity v_k m/s, chamber pressures p1, p2 Pa, pedal angle rad."""
        a = self._a
        return {"s_k": float(self._qpos[self._sq]), "v_k": float(self._qvel[self._sd]),
                "p1": float(self._act[a]), "p2": float(self._act[a + 1]),
                "pedal_angle": float(self._qpos[self._pq])}

    def check_state(self, t: float) -> None:
        """Raise :class:`SimulationDiverged` at time ``t`` s on a non-finite or
        non-physical state, or after MuJoCo reset the state."""
        for w, stat in self._fatal:
            if stat.number:
                raise SimulationDiverged(t, f"MuJoCo {mujoco.mjtWarning(w).name} (it reset the "
                                         f"state)", self.state())
        a, act = self._a, self._act
        p1, p2 = act[a], act[a + 1]
        s, v = self._qpos[self._sq], self._qvel[self._sd]
        # A sum is finite only if every term is (an overflow to inf is a divergence too).
        # The other coordinates need no check: MuJoCo resets a non-finite qpos or qvel
        # and raises one of the warnings above.
        finite = math.isfinite(p1 + p2 + s + v)
        p_max, s_hi = self.p_max, self._s_hi
        if finite and p1 <= p_max and p2 <= p_max and -1e-3 <= s <= s_hi and abs(v) <= 100.0:
            return
        if not finite:
            what = "non-finite state"
        elif p1 > p_max or p2 > p_max:
            what = f"chamber pressure above {p_max / 1e5:g} bar"
        elif not -1e-3 <= s <= s_hi:
            what = "piston more than 1 mm beyond its end stops"
        else:
            what = "piston speed above 100 m/s"
        raise SimulationDiverged(t, what, self.state())
