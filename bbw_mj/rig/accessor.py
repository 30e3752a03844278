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
from bbw_mj.jit import jit
from bbw_mj.params.testbed import Testbed
from bbw_mj.rig import stepping
from bbw_mj.rig.native import check_layout, efc_addresses, warning_addresses
from bbw_mj.rig.plant import HydraulicCylinder
# The compiled readers live beside the stepping (which the rig's methods call); the
# names stay importable from here.
from bbw_mj.rig.stepping import (_FATAL_WARNINGS, _FRICTION_DOF, STATE_NONFINITE,  # noqa: F401
                                 STATE_OK, STATE_PRESSURE, STATE_SPEED, STATE_STROKE,
                                 seal_friction_force, state_code)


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


@jit
def push_pad(xfrc, site_xmat, pad_body, pad_site, force_N):
    """The driver's push ``force_N`` N on the pad, perpendicular to the lever (site x axis)."""
    xfrc[pad_body, 0] = force_N * site_xmat[pad_site, 0]
    xfrc[pad_body, 1] = force_N * site_xmat[pad_site, 3]
    xfrc[pad_body, 2] = force_N * site_xmat[pad_site, 6]


@jit
def gap_between(site_xpos, a, b):
    """Distance between sites a and b, m."""
    dx = site_xpos[a, 0] - site_xpos[b, 0]
    dy = site_xpos[a, 1] - site_xpos[b, 1]
    dz = site_xpos[a, 2] - site_xpos[b, 2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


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
        stepping.run_forward(self.physics() if self.plant.native else None, self.plant,
                             self.data)

    def step_period(self, n_steps: int) -> None:
        """``n_steps`` (≥ 1) physics steps with the hydraulics, MuJoCo's sensors computed in
        the last one only (:func:`bbw_mj.rig.stepping.stepper`)."""
        if self._stepper is None:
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

    def state_code(self) -> int:
        """STATE_OK, or the :func:`state_code` of a non-physical state now."""
        return state_code(self.warning_addresses, self._act, self._qpos, self._qvel, self._a,
                          self._sq, self._sd, self.p_max, self._s_hi)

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
