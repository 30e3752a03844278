"""One headless run: a complete, serializable specification and its execution.

A :class:`RunSpec` holds every input of a run (plant testbed, the controller's
own model, feel profile, scenario, controller name and configuration, sensors,
timing).  It serializes to the ``params.toml`` attached to each log and back,
so ``bbw-mj run --from LOG`` repeats a run bit for bit.  :func:`execute`
writes the MCAP log, ``summary.json`` and the review plots into a folder.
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
from bbw_mj.params.toml import from_toml_table, to_toml_table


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
        if self.physics_step is not None and not (math.isfinite(self.physics_step)
                                                  and 0 < self.physics_step <= self.control_period):
            bad("physics_step", self.physics_step, f"0 < step <= control period {self.control_period:g} s")
        if self.duration is not None and not (math.isfinite(self.duration) and 0 <= self.duration <= 3600):
            bad("duration", self.duration, "0 <= duration <= 3600 s")

    def build_controller(self):
        from controllers import make_controller
        return make_controller(self.controller, self.controller_model or self.testbed,
                               self.control_period, **self.controller_config)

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
                  "controller_config": _tomlable(resolved),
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
                controller_config=_untoml(params.get("controller_config", {})),
                controller_model=testbed_from_table(params["controller_model"], where),
                sensors=from_toml_table(SensorConfig, params.get("sensors", {}), file=where),
                control_period=float(run["control_period"]),
                physics_step=float(run["physics_step"]),
                duration=float(run["duration"]))
        except KeyError as err:
            raise ParameterError(str(err.args[0]), None, "present in the log's params.toml",
                                 "missing table or key", where) from None


def _tomlable(table: dict) -> dict:
    out = {}
    for k, v in table.items():
        if isinstance(v, tuple):
            v = [list(x) if isinstance(x, tuple) else x for x in v]
        out[k] = v
    return out


def _untoml(table: dict) -> dict:
    out = {}
    for k, v in table.items():
        if isinstance(v, list):
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        out[k] = v
    return out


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


def run_spec_for(testbed: Testbed, feel: FeelProfile, scenario: Scenario, *,
                 controller: str = "feedback-linearization", setting: str = "ideal",
                 control_period: float = 1e-4, physics_step: float | None = None,
                 duration: float | None = None, seed: int = 1):
    """The :class:`~bbw_mj.run.RunSpec` of a closed-loop case, as ``bbw-mj run`` builds it
    (the realistic setting of :mod:`bbw_mj.presets`; a known spool lag compensated)."""
    from bbw_mj.params import presets
    from bbw_mj.params.sensors import SensorConfig
    from bbw_mj.runs.spec import RunSpec
    plant, model, sensors = testbed, testbed, SensorConfig(seed=seed)
    if setting == "realistic":
        st = presets.realistic(testbed, seed=seed)
        plant, model, sensors = st.plant, st.controller_model, st.sensors
    config: dict = {}
    if controller == "feedback-linearization":
        from controllers.feedback_linearization import valve_compensation_options
        config = valve_compensation_options(plant.valve)
    return RunSpec(testbed=plant, feel=feel, scenario=scenario, controller=controller,
                   controller_config=config, controller_model=model, sensors=sensors,
                   control_period=control_period, physics_step=physics_step,
                   duration=duration)
