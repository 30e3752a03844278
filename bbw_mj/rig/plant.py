"""The MuJoCo adapter of the hydraulics: the plant's step between ``mj_step1`` and ``mj_step2``.

The cylinder is four plain actuators on the piston slide (models/testbed.xml):
``cylinder`` (ctrl = the valve command U), ``piston_force`` (ctrl = the step's
force, N), ``chamber_1`` and ``chamber_2`` whose activations are the chamber
pressures p1, p2 (Pa), followed by ``spool_position`` and ``spool_velocity``
(the spool's x and ẋ) with ``valve.spool_dynamics``: ``data.act`` holds the
whole hydraulic state, contiguous from :attr:`HydraulicCylinder.act_adr`.

Each physics step is ``mj_step1`` → :meth:`HydraulicCylinder.advance` →
``mj_step2`` (no MuJoCo callback): the advance calls
:func:`bbw_mj.physics.hydraulics.hydraulic_step` (eqs. (2), (6), (7): the
staggered coupling, the spool, the trapezoidal chamber pressures, the flows,
docs/numerics.md) on the state at the step's start (act, qpos, qvel, and qacc
of the previous step, which ``mj_step1`` leaves untouched) and U, writes the
force p1·A1 − p2·A2 of eq. (2) into ``piston_force``'s ctrl and the new
activations act + act_dot·dt, the Euler update MuJoCo gave the activations of
the former ``dyntype="user"`` actuator; after ``mj_step2`` the rates go into
``data.act_dot``, as MuJoCo's own derivative of those activations.  The activations' own ctrl stays 0, so
MuJoCo's integrator leaves them as written (their rates do not go through
ctrl, which MuJoCo resets as a bad control above 1e10: fast pressure transients
reach such rates in Pa/s).  ``mj_step2`` integrates with Euler (or implicit):
RK4 is refused.  The compiled step (:mod:`bbw_mj.rig.plant_native`, called from
:mod:`bbw_mj.rig.stepping`) serves the constant bulk modulus; entrained air
(and ``BBW_MJ_NATIVE=0``) runs the same function in Python.
"""

from __future__ import annotations

import functools
import os

import mujoco
import numpy as np

from bbw_mj.errors import BbwError
from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.hydraulics import hydraulic_step, spool_coefficients, step_constants
from bbw_mj.rig.plant_layout import (H_ACT, H_DOF, H_FORCE, H_QPOS, H_SPOOL, H_VALVE,
                                     N_CONSTANTS, N_INDICES, S_CAVITATION, S_FORCE,
                                     S_OPENING, S_Q1, S_Q2, S_Q_LEAK, STATE_FIELDS)

#: θ of the chamber pressure step (:func:`bbw_mj.physics.hydraulics.implicit_chamber_pressure`):
#: ½, the trapezoidal rule (docs/numerics.md).
THETA = 0.5

#: The actuators whose activations are the hydraulic state, in act order.
STATE_ACTUATORS = ("chamber_1", "chamber_2", "spool_position", "spool_velocity")
#: The actuator whose ctrl the plant sets to the piston force, N.
FORCE_ACTUATOR = "piston_force"


class PlantConfigError(BbwError):
    """The compiled model cannot host the hydraulic plant as configured."""


class HydraulicCylinder:
    """Hydraulics of the cylinder's actuators (module docstring) in one compiled model."""

    def __init__(self, model: mujoco.MjModel, testbed: Testbed,
                 actuator: str = "cylinder", joint: str = "piston_slide"):
        if model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
            raise PlantConfigError(
                "integrator RK4: mj_step2, between whose halves the hydraulics run, "
                "integrates with Euler; use Euler, implicit or implicitfast (docs/numerics.md)")
        spool = testbed.valve.spool_dynamics
        n_act = 4 if spool else 2
        #: The actuator whose ctrl is the valve command U (its ctrl index).
        self.actuator_id = _actuator(model, actuator, dyn=False, force=False, limited=True)
        self.force_ctrl = _actuator(model, FORCE_ACTUATOR, dyn=False, force=True, limited=False)
        names = STATE_ACTUATORS[:n_act]
        ids = [_actuator(model, name, dyn=True, force=False, limited=False,
                         hint=f"spool_dynamics={spool} needs {', '.join(names)} "
                              "(build the model from the same testbed)") for name in names]
        self.act_adr = int(model.actuator_actadr[ids[0]])
        if [int(model.actuator_actadr[i]) for i in ids] != list(range(self.act_adr,
                                                                      self.act_adr + n_act)):
            raise PlantConfigError(f"the activations of {', '.join(names)} must be contiguous")
        if spool != _has(model, STATE_ACTUATORS[2]):
            raise PlantConfigError(
                f"the model {'lacks' if spool else 'has'} the spool's actuators; "
                f"spool_dynamics={spool} (build the model from the same testbed)")
        self.act_num = n_act
        jnt = model.joint(joint)
        self.qpos_adr = int(jnt.qposadr[0])
        self.dof_adr = int(jnt.dofadr[0])
        self.model = model
        self.dt = float(model.opt.timestep)
        self.testbed = testbed
        self._cache_constants(testbed)
        #: The last step's values (plant_layout.STATE_FIELDS), written by both steps.
        self.state = np.zeros(len(STATE_FIELDS))
        if spool:
            #: (a00, a01, a10, a11, b0, b1) of the exact discretization
            self._spool_coef = spool_coefficients(testbed.valve.spool_frequency,
                                                  testbed.valve.spool_damping, self.dt)
        #: The constant arguments of :func:`hydraulic_step`, as floats and as the array
        #: the compiled step reads.
        self._step_constants = step_constants(
            testbed.cylinder, testbed.valve, testbed.fluid, testbed.friction, self.dt,
            self.theta, self._spool_coef if spool else None)
        self.constants = np.array(self._step_constants, dtype=np.float64)
        assert self.constants.shape == (N_CONSTANTS,)
        #: Indices of the compiled step (plant_layout.H_*).
        self.indices = np.zeros(N_INDICES, dtype=np.int64)
        self.indices[H_VALVE], self.indices[H_FORCE] = self.actuator_id, self.force_ctrl
        self.indices[H_ACT], self.indices[H_QPOS] = self.act_adr, self.qpos_adr
        self.indices[H_DOF], self.indices[H_SPOOL] = self.dof_adr, 1 if spool else 0
        self._step = functools.partial(hydraulic_step, *self._step_constants)
        #: The compiled step serves this plant (:mod:`bbw_mj.rig.plant_native`): the
        #: constant bulk modulus, numba importable, ``BBW_MJ_NATIVE`` not "0".
        self.native = _native_wanted(self)

    def _cache_constants(self, tb: Testbed) -> None:
        """Copies of the testbed's values, for readers (the step uses ``_step_constants``)."""
        c, f, v, fr = tb.cylinder, tb.fluid, tb.valve, tb.friction
        self.A1, self.A2 = c.A1, c.A2
        self.L, self.L0 = c.stroke, c.dead_length
        self.k = v.flow_coefficient
        self.p_cr = v.p_transition
        self.underlap = v.underlap
        self.p_supply, self.p_tank = f.p_supply, f.p_tank
        self.p_floor = f.p_vapour
        self.leak = fr.leakage
        self.fluid = f
        self.constant_modulus = f.air_fraction == 0.0
        self.theta = THETA

    # -- the step, in Python ------------------------------------------------
    def advance(self, data: mujoco.MjData, advance: bool = True) -> None:
        """The hydraulic step on ``data``'s state now (call between ``mj_step1`` and
        ``mj_step2``): the step's values into :attr:`state`, the force into the
        piston-force ctrl and, with ``advance``, the new activations.  Returns the rates
        (dp1, dp2, dx, dxd) for :meth:`write_rates`.  The Python twin of
        :func:`bbw_mj.rig.plant_native.hydraulics_update` (same operations)."""
        a = self.act_adr
        act = data.act
        spool = self.act_num == 4
        x = act.item(a + 2) if spool else 0.0
        xd = act.item(a + 3) if spool else 0.0
        (dp1, dp2, dx, dxd, force, q1, q2, q_leak, opening, cavitated) = self._step(
            act.item(a), act.item(a + 1), x, xd,
            data.qpos.item(self.qpos_adr), data.qvel.item(self.dof_adr),
            data.qacc.item(self.dof_adr), data.ctrl.item(self.actuator_id))
        data.ctrl[self.force_ctrl] = force
        if advance:
            dt = self.dt
            act[a] = act.item(a) + dp1 * dt
            act[a + 1] = act.item(a + 1) + dp2 * dt
            if spool:
                act[a + 2] = x + dx * dt
                act[a + 3] = xd + dxd * dt
        st = self.state
        if cavitated:
            st[S_CAVITATION] += 1.0
        st[S_FORCE], st[S_Q1], st[S_Q2], st[S_Q_LEAK], st[S_OPENING] = (
            force, q1, q2, q_leak, opening)
        return dp1, dp2, dx, dxd

    def write_rates(self, data: mujoco.MjData, rates) -> None:
        """The rates of :meth:`advance` into ``data.act_dot`` (after ``mj_step2`` or
        ``mj_forward``, which set the chamber activations' act_dot to their ctrl, 0)."""
        a = self.act_adr
        data.act_dot[a:a + self.act_num] = rates[:self.act_num]

    def step(self, data: mujoco.MjData, n: int = 1) -> None:
        """``n`` physics steps of ``data`` with the Python hydraulic step (mj_step1 →
        :meth:`advance` → mj_step2)."""
        model = self.model
        for _ in range(n):
            mujoco.mj_step1(model, data)
            rates = self.advance(data)
            mujoco.mj_step2(model, data)
            self.write_rates(data, rates)

    def forward(self, data: mujoco.MjData) -> None:
        """``mj_forward`` with the hydraulics: the force of the state now (the step's
        values into :attr:`state`, nothing advanced), then MuJoCo's forward dynamics."""
        rates = self.advance(data, advance=False)
        mujoco.mj_forward(self.model, data)
        self.write_rates(data, rates)

    @property
    def force(self) -> float:
        """Piston force of the last step, N."""
        return float(self.state[S_FORCE])

    @property
    def q1(self) -> float:
        """Valve flow into chamber 1 in the last step, m³/s."""
        return float(self.state[S_Q1])

    @property
    def q2(self) -> float:
        """Valve flow into chamber 2 in the last step, m³/s."""
        return float(self.state[S_Q2])

    @property
    def q_leak(self) -> float:
        """Internal leakage 1 → 2 in the last step, m³/s."""
        return float(self.state[S_Q_LEAK])

    @property
    def valve_opening(self) -> float:
        """Spool position (= command for the ideal valve) in the last step."""
        return float(self.state[S_OPENING])

    @property
    def cavitation_steps(self) -> int:
        """Steps in which a chamber pressure sat at the cavitation floor."""
        return int(self.state[S_CAVITATION])

    # -- helpers ------------------------------------------------------------
    def pressures(self, data: mujoco.MjData) -> tuple[float, float]:
        """(p1, p2) now, Pa."""
        return float(data.act[self.act_adr]), float(data.act[self.act_adr + 1])

    def set_pressures(self, data: mujoco.MjData, p1: float, p2: float) -> None:
        data.act[self.act_adr] = p1
        data.act[self.act_adr + 1] = p2


def _has(model, name: str) -> bool:
    try:
        model.actuator(name)
    except KeyError:
        return False
    return True


def _actuator(model, name: str, *, dyn: bool, force: bool, limited: bool, hint: str = "") -> int:
    """The id of actuator ``name`` after checking what the plant relies on: one control at
    ctrl[id]; ``dyn``: one integrator activation, else none; ``force``: gain 1 (its ctrl is
    the force), else gain 0; no bias; ``limited``: whether its ctrl is clamped."""
    if not _has(model, name):
        raise PlantConfigError(f"the model has no actuator '{name}'" + (f"; {hint}" if hint else ""))
    i = model.actuator(name).id
    problems = []
    if int(model.actuator_ctrladr[i]) != i or int(model.actuator_ctrlnum[i]) != 1:
        problems.append("one control at ctrl[id]")
    want_dyn = mujoco.mjtDyn.mjDYN_INTEGRATOR if dyn else mujoco.mjtDyn.mjDYN_NONE
    if model.actuator_dyntype[i] != want_dyn or int(model.actuator_actnum[i]) != (1 if dyn else 0):
        problems.append("dyntype integrator, one activation" if dyn else "no dynamics")
    if (model.actuator_gaintype[i] != mujoco.mjtGain.mjGAIN_FIXED
            or model.actuator_gainprm[i, 0] != (1.0 if force else 0.0)):
        problems.append(f"fixed gain {1 if force else 0}")
    if model.actuator_biastype[i] != mujoco.mjtBias.mjBIAS_NONE:
        problems.append("no bias")
    if bool(model.actuator_ctrllimited[i]) != limited:
        problems.append("ctrllimited" if limited else "unlimited ctrl")
    if dyn and (model.actuator_actlimited[i] or model.actuator_actearly[i]):
        problems.append("unlimited activation, no actearly")
    if problems:
        raise PlantConfigError(f"actuator '{name}' must have {', '.join(problems)} "
                               "(models/testbed.xml)")
    return int(i)


def _native_wanted(plant: HydraulicCylinder) -> bool:
    if os.environ.get("BBW_MJ_NATIVE", "1") == "0":
        return False
    from bbw_mj.rig import plant_native
    return plant_native.supports(plant)
