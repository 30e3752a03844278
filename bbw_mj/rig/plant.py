"""The MuJoCo adapter: chamber pressures as activation states of actuator ``cylinder``.

Activations p1, p2 (and the spool position and rate, with
``valve.spool_dynamics``) of the actuator hold the hydraulic state.  Each
physics step, ``mjcb_act_dyn`` calls :func:`bbw_mj.physics.hydraulics.hydraulic_step`
(eqs. (6), (7): the staggered coupling, the spool, the trapezoidal chamber
pressures, the flows, docs/numerics.md) and writes its rates to ``act_dot``,
so MuJoCo's Euler update of the activations lands exactly on the new state;
``mjcb_act_bias`` returns the step's force p1·A1 − p2·A2 of eq. (2), from the
pressures at the step's start.  Valid for the Euler and implicit(fast)
integrators, whose activation update is Euler; RK4 is refused.

MuJoCo callbacks are process-global: :func:`hydraulics_installed` registers
plants per model and restores the previous callbacks on exit; with one plant
and its data it installs the compiled callbacks of :mod:`bbw_mj.rig.plant_native`
instead.  Compile models *before* entering it: MuJoCo's compiler runs the
pipeline once, and the bindings raise "Python exception raised" if a Python
callback is installed.
"""

from __future__ import annotations

import contextlib
import functools
import os
import threading
from typing import Iterator

import mujoco

from bbw_mj.errors import BbwError
from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.hydraulics import hydraulic_step, spool_coefficients, step_constants

#: θ of the chamber pressure step (:func:`bbw_mj.physics.hydraulics.implicit_chamber_pressure`):
#: ½, the trapezoidal rule (docs/numerics.md).
THETA = 0.5


class PlantConfigError(BbwError):
    """The compiled model cannot host the hydraulic plant as configured."""


class HydraulicCylinder:
    """Hydraulics of the ``cylinder`` actuator of one compiled model."""

    def __init__(self, model: mujoco.MjModel, testbed: Testbed,
                 actuator: str = "cylinder", joint: str = "piston_slide"):
        if model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
            raise PlantConfigError(
                "integrator RK4 evaluates the callbacks four times per step; the hydraulic "
                "plant needs Euler, implicit or implicitfast (docs/numerics.md)")
        act = model.actuator(actuator)
        self.actuator_id = act.id
        self.act_adr = int(model.actuator_actadr[act.id])
        self.act_num = int(model.actuator_actnum[act.id])
        spool = testbed.valve.spool_dynamics
        if self.act_num != (4 if spool else 2):
            raise PlantConfigError(
                f"actuator '{actuator}' has actdim {self.act_num}; spool_dynamics={spool} "
                f"needs {4 if spool else 2} (build the model from the same testbed)")
        if model.actuator_actearly[act.id]:
            raise PlantConfigError(f"actuator '{actuator}' must not set actearly")
        jnt = model.joint(joint)
        self.qpos_adr = int(jnt.qposadr[0])
        self.dof_adr = int(jnt.dofadr[0])
        self.model_address = model._address
        self.model = model
        self.dt = float(model.opt.timestep)
        self.testbed = testbed
        self._cache_constants(testbed)
        # Last step's values, for sensors and logs (see the properties below).
        self._q1 = self._q2 = self._q_leak = 0.0
        self._valve_opening = 0.0
        self._force = 0.0
        self._cavitation_steps = 0
        self._native_state = None   # set while the compiled callbacks serve this plant
        self._data = None
        if spool:
            #: (a00, a01, a10, a11, b0, b1) of the exact discretization
            self._spool_coef = spool_coefficients(testbed.valve.spool_frequency,
                                                  testbed.valve.spool_damping, self.dt)
        #: The constant arguments of :func:`hydraulic_step` (plant_native copies them).
        self._step_constants = step_constants(
            testbed.cylinder, testbed.valve, testbed.fluid, testbed.friction, self.dt,
            self.theta, self._spool_coef if spool else None)
        self._step = functools.partial(hydraulic_step, *self._step_constants)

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

    # -- MuJoCo callbacks ---------------------------------------------------
    def _bind(self, d) -> None:
        """Cache views of the MjData arrays the callback touches (they stay valid)."""
        self._data = d
        self._act, self._act_dot = d.act, d.act_dot
        self._qpos, self._qvel, self._qacc, self._ctrl = d.qpos, d.qvel, d.qacc, d.ctrl

    def act_dyn(self, m, d, i) -> float:
        """Advance p1, p2 (and the spool) by one step: write act_dot, keep the step's values."""
        if d is not self._data:
            self._bind(d)
        a = self.act_adr
        act = self._act
        spool = self.act_num == 4
        (dp1, dp2, dx, dxd, self._force, self._q1, self._q2, self._q_leak,
         self._valve_opening, cavitated) = self._step(
            act.item(a), act.item(a + 1),
            act.item(a + 2) if spool else 0.0, act.item(a + 3) if spool else 0.0,
            self._qpos.item(self.qpos_adr), self._qvel.item(self.dof_adr),
            self._qacc.item(self.dof_adr), self._ctrl.item(self.actuator_id))
        act_dot = self._act_dot
        act_dot[a] = dp1
        act_dot[a + 1] = dp2
        if spool:
            act_dot[a + 2] = dx
            act_dot[a + 3] = dxd
        if cavitated:
            self._cavitation_steps += 1
        return 0.0

    def act_bias(self, m, d, i) -> float:
        """Force on the piston slide from the pressures at the start of the step, N."""
        return self._force

    def _value(self, index: int, attr: str) -> float:
        st = self._native_state
        return float(st[index]) if st is not None else getattr(self, attr)

    @property
    def force(self) -> float:
        """Piston force of the last step, N."""
        return self._value(0, "_force")

    @property
    def q1(self) -> float:
        """Valve flow into chamber 1 in the last step, m³/s."""
        return self._value(1, "_q1")

    @property
    def q2(self) -> float:
        """Valve flow into chamber 2 in the last step, m³/s."""
        return self._value(2, "_q2")

    @property
    def q_leak(self) -> float:
        """Internal leakage 1 → 2 in the last step, m³/s."""
        return self._value(3, "_q_leak")

    @property
    def valve_opening(self) -> float:
        """Spool position (= command for the ideal valve) in the last step."""
        return self._value(4, "_valve_opening")

    @property
    def cavitation_steps(self) -> int:
        """Steps in which a chamber pressure sat at the cavitation floor."""
        return int(self._value(5, "_cavitation_steps"))

    # -- helpers ------------------------------------------------------------
    def pressures(self, data: mujoco.MjData) -> tuple[float, float]:
        """(p1, p2) now, Pa."""
        return float(data.act[self.act_adr]), float(data.act[self.act_adr + 1])

    def set_pressures(self, data: mujoco.MjData, p1: float, p2: float) -> None:
        data.act[self.act_adr] = p1
        data.act[self.act_adr + 1] = p2


# -- process-global callback dispatch --------------------------------------
_PLANTS: dict[int, HydraulicCylinder] = {}
_SAVED: list[tuple] = []


def _dispatch_dyn(m, d, i):
    plant = _PLANTS.get(m._address)
    if plant is not None and i == plant.actuator_id:
        return plant.act_dyn(m, d, i)
    prev = _SAVED[0][0] if _SAVED else None
    return prev(m, d, i) if prev is not None else 0.0


def _dispatch_bias(m, d, i):
    plant = _PLANTS.get(m._address)
    if plant is not None and i == plant.actuator_id:
        return plant._force
    prev = _SAVED[0][1] if _SAVED else None
    return prev(m, d, i) if prev is not None else 0.0


#: Users of the compiled callbacks and the callbacks they replaced (guarded by the lock).
_NATIVE_LOCK = threading.Lock()
_NATIVE: list = [0, None]


def _native_wanted(plants, data) -> bool:
    if data is None or len(plants) != 1 or _PLANTS or _SAVED:
        return False
    if os.environ.get("BBW_MJ_NATIVE", "1") == "0":
        return False
    from bbw_mj.rig import plant_native
    return plant_native.supports(plants[0], data)


@contextlib.contextmanager
def hydraulics_installed(*plants: HydraulicCylinder, data=None) -> Iterator[None]:
    """Install the hydraulic callbacks for ``plants``; restore the previous ones on exit.

    With one plant and its ``data`` given, and numba importable, the compiled
    callbacks of :mod:`bbw_mj.rig.plant_native` run (the same step function,
    bit-identical results, ~3× faster; ``BBW_MJ_NATIVE=0`` disables them); several
    threads may each run their own such plant at once.  Otherwise nested
    and concurrent uses (several models in one process) share one pair of
    dispatching Python callbacks; a model without a registered plant falls
    through to whatever callbacks were installed before.
    """
    if _native_wanted(plants, data):
        from bbw_mj.rig import plant_native
        plant = plants[0]
        plant._native_state = plant_native.bind(plant, data)
        # The compiled callbacks serve any number of (model, data) pairs at once (threads):
        # the first user installs them, the last one restores what was there before.
        with _NATIVE_LOCK:
            if _NATIVE[0] == 0:
                _NATIVE[1] = (mujoco.get_mjcb_act_dyn(), mujoco.get_mjcb_act_bias())
                dyn, bias = plant_native.callbacks()
                mujoco.set_mjcb_act_dyn(dyn)
                mujoco.set_mjcb_act_bias(bias)
            _NATIVE[0] += 1
        try:
            yield
        finally:
            with _NATIVE_LOCK:
                _NATIVE[0] -= 1
                if _NATIVE[0] == 0:
                    mujoco.set_mjcb_act_dyn(_NATIVE[1][0])
                    mujoco.set_mjcb_act_bias(_NATIVE[1][1])
                    _NATIVE[1] = None
            st = plant._native_state
            plant._force, plant._q1, plant._q2, plant._q_leak, plant._valve_opening = st[:5]
            plant._cavitation_steps = int(st[5])
            plant._native_state = None
            plant_native.unbind(plant)
        return
    added = []
    for plant in plants:
        if plant.model_address in _PLANTS and _PLANTS[plant.model_address] is not plant:
            raise PlantConfigError("another hydraulic plant is already installed for this model")
        if plant.model_address not in _PLANTS:
            _PLANTS[plant.model_address] = plant
            added.append(plant.model_address)
    if not _SAVED:
        _SAVED.append((mujoco.get_mjcb_act_dyn(), mujoco.get_mjcb_act_bias()))
        mujoco.set_mjcb_act_dyn(_dispatch_dyn)
        mujoco.set_mjcb_act_bias(_dispatch_bias)
        owner = True
    else:
        owner = False
    try:
        yield
    finally:
        for address in added:
            _PLANTS.pop(address, None)
        if owner:
            prev_dyn, prev_bias = _SAVED.pop()
            mujoco.set_mjcb_act_dyn(prev_dyn)
            mujoco.set_mjcb_act_bias(prev_bias)
