"""The run specification: every input of one run, built for a setting, simulated, serialized.

A :class:`RunSpec` holds the plant testbed, the controller's own model, feel
profile, scenario, controller name and options, sensors and timing.
:meth:`RunSpec.for_setting` is the one constructor of a closed-loop case as
``bbw-mj run``, sweeps, comparisons and the paper's experiment build it;
:meth:`RunSpec.simulate` is the one place a spec becomes a loop run.  It
serializes to the ``params.toml`` attached to each log and back
(:func:`spec_from_log`), so ``bbw-mj run --from LOG`` repeats a run bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from bbw_mj.errors import ParameterError
from bbw_mj.feel.profile import (
    FeelProfile,
    feel_profile_from_toml_table,
    feel_profile_to_toml_table,
)
from bbw_mj.params.scenarios import Scenario, scenario_from_table
from bbw_mj.params.sensors import SensorConfig
from bbw_mj.params.testbed import Testbed, testbed_from_table
from bbw_mj.loop.timing import LoopTiming
from bbw_mj.params import presets
from bbw_mj.params.toml import from_toml_table, to_toml_table, tomlable, untomlable


@dataclass(frozen=True)
class RunSpec:
    """Everything a run depends on (SI units)."""

    testbed: Testbed                 #: the plant
    feel: FeelProfile
    scenario: Scenario
    controller: str = "feedback-linearization"
    controller_config: dict = field(default_factory=dict)   #: options of make_controller
    controller_model: Testbed | None = None                  #: None: the plant itself
    sensors: SensorConfig = field(default_factory=SensorConfig)
    control_period: float = 1e-4     #: s
    physics_step: float | None = None  #: s, None: the model's default
    duration: float | None = None    #: s, None: the scenario's

    def __post_init__(self) -> None:
        def bad(name, value, allowed):
            raise ParameterError(name, value, allowed)
        if not (isinstance(self.control_period, (int, float)) and math.isfinite(self.control_period)
                and 0 < self.control_period <= 0.1):
            bad("control_period", self.control_period, "0 < period <= 0.1 s (control rate >= 10 Hz)")
        if self.physics_step is not None:
            LoopTiming(self.physics_step, self.control_period)   # a whole multiple, checked
        if self.duration is not None and not (math.isfinite(self.duration) and 0 <= self.duration <= 3600):
            bad("duration", self.duration, "0 <= duration <= 3600 s")

    @classmethod
    def for_setting(cls, testbed: Testbed, feel: FeelProfile, scenario: Scenario, *,
                    controller: str = "feedback-linearization", setting: str = "ideal",
                    seed: int = 1, plant_changes: dict | None = None,
                    plant_options: bool = True, **timing) -> "RunSpec":
        """The closed-loop case of ``testbed`` in ``setting`` (:mod:`bbw_mj.params.presets`).

        ``plant_changes`` (dotted testbed fields) change the plant after the
        setting, not the controller's model (e.g. a spool the controller does
        not know of).  With ``plant_options`` the controller gets the options
        its registry entry gives for the plant (e.g. feedback linearization
        compensates a known spool lag).  ``timing``: control_period,
        physics_step, duration (s).
        """
        from controllers import controller_entry
        entry = controller_entry(controller)
        st = presets.setting(setting, testbed, seed=seed)
        plant = st.plant.replace(**plant_changes) if plant_changes else st.plant
        config = entry.plant_options(plant) if plant_options else {}
        return cls(testbed=plant, feel=feel, scenario=scenario, controller=controller,
                   controller_config=config, controller_model=st.controller_model,
                   sensors=st.sensors, **timing)

    def build_controller(self):
        """The controller, built for its own model and the control period."""
        from controllers import make_controller
        return make_controller(self.controller, self.controller_model or self.testbed,
                               self.control_period, **self.controller_config)

    def simulate(self, *, sinks=(), record: bool = True):
        """Run the case in the loop (:func:`bbw_mj.loop.simulate.simulate`); a SimResult."""
        from bbw_mj.loop.simulate import simulate
        return simulate(self.testbed, self.feel, self.scenario, self.build_controller(),
                        control_period=self.control_period, physics_step=self.physics_step,
                        sensors=self.sensors, duration=self.duration,
                        controller_testbed=self.controller_model, sinks=sinks, record=record)

    # -- params.toml ------------------------------------------------------------
    def to_tables(self) -> tuple[dict, dict]:
        """(params table, scenario table), every default filled in."""
        ctl = self.build_controller()
        config = getattr(ctl, "config", None)
        resolved = to_toml_table(config) if dataclasses.is_dataclass(config) else \
            dict(self.controller_config)
        from bbw_mj.rig.spec import build_model
        run = {"controller": self.controller, "control_period": self.control_period,
               "physics_step": self.physics_step or float(build_model(self.testbed).opt.timestep),
               "duration": self.duration if self.duration is not None else self.scenario.duration}
        params = {"run": run, "testbed": to_toml_table(self.testbed),
                  "controller_model": to_toml_table(self.controller_model or self.testbed),
                  "controller_config": tomlable(resolved),
                  "feel": feel_profile_to_toml_table(self.feel),
                  "sensors": to_toml_table(self.sensors)}
        return params, self.scenario.to_table()

    @classmethod
    def from_tables(cls, params: dict, scenario: dict, where: str = "params.toml") -> "RunSpec":
        try:
            run = params["run"]
            return cls(
                testbed=testbed_from_table(params["testbed"], where),
                feel=feel_profile_from_toml_table(params["feel"], file=where),
                scenario=scenario_from_table(scenario, where),
                controller=str(run["controller"]),
                controller_config=untomlable(params.get("controller_config", {})),
                controller_model=testbed_from_table(params["controller_model"], where),
                sensors=from_toml_table(SensorConfig, params.get("sensors", {}), file=where),
                control_period=float(run["control_period"]),
                physics_step=float(run["physics_step"]),
                duration=float(run["duration"]))
        except KeyError as err:
            raise ParameterError(str(err.args[0]), None, "present in the log's params.toml",
                                 "missing table or key", where) from None


def spec_from_log(path) -> RunSpec:
    """The run specification attached to a log (``params.toml``, ``scenario.toml``)."""
    import tomllib

    from bbw_mj.logs.mcap import LogError, read_log
    log = read_log(path)
    try:
        params = tomllib.loads(log.attachments["params.toml"].decode())
        scenario = tomllib.loads(log.attachments["scenario.toml"].decode())
    except KeyError as err:
        raise LogError(f"{path}: no {err.args[0]} attachment (not a bbw-mj run log)") from None
    return RunSpec.from_tables(params, scenario, f"{path}:params.toml")
