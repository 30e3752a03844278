"""The run specification: every input of one run, built for a setting, simulated, serialized.

A :class:`RunSpec` holds the plant testbed, the controller's own model, feel
profile, scenario, controller name and options, sensors and timing.
:meth:`RunSpec.for_setting` is the one constructor of a closed-loop case as
``bbw-mj run``, sweeps, comparisons and the paper's experiment build it;
:meth:`RunSpec.simulate` is the one place a spec becomes a loop run.  It
serializes to the ``params.toml`` attached to each log and back
(:func:`spec_from_log`), so ``bbw-mj run --from LOG`` repeats a run bit for bit.

``controller`` is a controller spec (:data:`bbw_mj.controllers.registry.SPEC_FORMS`): a
built-in or plug-in name, ``path/to/file.py:Class`` or ``pkg.module:Class``.  A
controller that is not a built-in adds a ``[controller]`` table to ``params.toml``:
its spec, where it was resolved from (file and SHA-256, module, or entry point and
distribution), its class and ``name``, and its parameters (its ``config`` and, for a
compiled controller, its ``params`` array); ``[controller_config]`` then holds the
options it was built with, which a rerun passes again.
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
from bbw_mj.params.scenarios import MAX_DURATION, Scenario, scenario_from_table
from bbw_mj.params.sensors import SensorConfig
from bbw_mj.params.testbed import Testbed
from bbw_mj.loop.timing import LoopTiming
from bbw_mj.params import presets
from bbw_mj.params.fields import check_fields, option, quantity
from bbw_mj.params.toml import (
    from_toml_table,
    parse_toml,
    to_toml_table,
    tomlable,
    untomlable,
)
from bbw_mj.controllers.registry import (
    DEFAULT_CONTROLLER,
    REGISTRY,
    SPEC_FORMS,
    ControllerSpecError,
    check_options,
    check_spec_form,
    closed_loop_entry,
    controller_entry,
    file_sha256,
)


@dataclass(frozen=True)
class RunSpec:
    """Everything a run depends on (SI units)."""

    testbed: Testbed                 #: the plant
    feel: FeelProfile
    scenario: Scenario
    controller: str = DEFAULT_CONTROLLER   #: a controller spec (SPEC_FORMS)
    controller_config: dict = field(default_factory=dict)   #: options of make_controller
    controller_model: Testbed | None = None                  #: None: the plant itself
    sensors: SensorConfig = field(default_factory=SensorConfig)
    control_period: float = 1e-4     #: s
    physics_step: float | None = None  #: s, None: the model's default
    duration: float | None = None    #: s, None: the scenario's

    def __post_init__(self) -> None:
        def bad(name, value, allowed):
            raise ParameterError(name, value, allowed)
        if not isinstance(self.controller, str) or not self.controller.strip():
            raise ControllerSpecError(self.controller, "not a controller spec (a string)",
                                      SPEC_FORMS)
        if not (isinstance(self.control_period, (int, float)) and math.isfinite(self.control_period)
                and 0 < self.control_period <= 0.1):
            bad("control_period", self.control_period, "0 < period <= 0.1 s (control rate >= 10 Hz)")
        if self.physics_step is not None:
            LoopTiming(self.physics_step, self.control_period)   # a whole multiple, checked
        if self.duration is not None and not (math.isfinite(self.duration) and 0 <= self.duration <= 3600):
            bad("duration", self.duration, "0 <= duration <= 3600 s")

    @classmethod
    def for_setting(cls, testbed: Testbed, feel: FeelProfile, scenario: Scenario, *,
                    controller: str = DEFAULT_CONTROLLER, setting: str = "ideal",
                    seed: int = 1, plant_changes: dict | None = None,
                    plant_options: bool = True, controller_options: dict | None = None,
                    **timing) -> "RunSpec":
        """The closed-loop case of ``testbed`` in ``setting`` (:mod:`bbw_mj.params.presets`).

        ``plant_changes`` (dotted testbed fields) change the plant after the
        setting, not the controller's model (e.g. a spool the controller does
        not know of).  With ``plant_options`` the controller gets the options
        its registry entry gives for the plant (e.g. feedback linearization
        compensates a known spool lag) and for the feel and scenario (e.g. the
        state-feedback design's operating points).  ``controller_options`` (e.g.
        ``bbw-mj run --controller-option``) are given to the controller over those,
        checked against its configuration first (:func:`~bbw_mj.controllers.registry.
        check_options`).  ``timing``: control_period, physics_step, duration (s).
        """
        entry = closed_loop_entry(controller)
        options = check_options(controller, dict(controller_options or {}))
        st = presets.setting(setting, testbed, seed=seed)
        plant = st.plant.replace(**plant_changes) if plant_changes else st.plant
        config = ({**entry.case_options(feel, scenario), **entry.plant_options(plant)}
                  if plant_options else {})
        config.update(options)
        return cls(testbed=plant, feel=feel, scenario=scenario, controller=controller,
                   controller_config=config, controller_model=st.controller_model,
                   sensors=st.sensors, **timing)

    def build_controller(self):
        """The controller, built for its own model and the control period."""
        from bbw_mj.controllers import make_controller
        return make_controller(self.controller, self.controller_model or self.testbed,
                               self.control_period, **self.controller_config)

    def simulate(self, *, sinks=(), record: bool = True, controller=None):
        """Run the case in the loop (:func:`bbw_mj.loop.simulate.simulate`); a SimResult.

        The scenario's bounds at this control rate are checked first
        (:func:`bbw_mj.params.scenarios.check_scenario`), so every way of running a
        spec (``bbw-mj run``, a sweep case with or without its log, compare,
        optimize) accepts and refuses the same scenarios.  ``controller``: this spec's
        controller when already built (:meth:`build_controller`, not yet run), so
        that a design or tuning is not done twice."""
        from bbw_mj.loop.simulate import simulate
        from bbw_mj.params.scenarios import check_scenario
        check_scenario(self.scenario, self.control_period)
        if controller is None:
            controller = self.build_controller()
        return simulate(self.testbed, self.feel, self.scenario, controller,
                        control_period=self.control_period, physics_step=self.physics_step,
                        sensors=self.sensors, duration=self.duration,
                        controller_testbed=self.controller_model, sinks=sinks, record=record)

    # -- params.toml ------------------------------------------------------------
    def to_tables(self, controller=None) -> tuple[dict, dict]:
        """(params table, scenario table), every default filled in; ``controller``: this
        spec's controller when already built (its resolved configuration is read)."""
        ctl = controller if controller is not None else self.build_controller()
        config = getattr(ctl, "config", None)
        entry = controller_entry(self.controller)
        resolved = to_toml_table(config) if dataclasses.is_dataclass(config) and entry.builtin \
            else dict(self.controller_config)
        from bbw_mj.rig.spec import build_model
        run = {"controller": entry.identity.get("canonical", self.controller),
               "control_period": self.control_period,
               "physics_step": self.physics_step or float(build_model(self.testbed).opt.timestep),
               "duration": self.duration if self.duration is not None else self.scenario.duration}
        params = {"run": run, "testbed": to_toml_table(self.testbed),
                  "controller_model": to_toml_table(self.controller_model or self.testbed),
                  "controller_config": tomlable(resolved),
                  "feel": feel_profile_to_toml_table(self.feel),
                  "sensors": to_toml_table(self.sensors)}
        if not entry.builtin:
            params["controller"] = controller_table(entry, ctl)
        return params, self.scenario.to_table()

    @classmethod
    def from_tables(cls, params: dict, scenario: dict, where: str = "params.toml",
                    scenario_where: str | None = None) -> "RunSpec":
        """The spec of a ``params.toml`` and ``scenario.toml`` table, checked field by field
        as parameter files are; every error is a ParameterError naming ``where`` (or
        ``scenario_where`` for the scenario)."""
        for table, name in ((params, "params.toml"), (scenario, "scenario.toml")):
            if not isinstance(table, dict):
                raise ParameterError("<top level>", table, f"a {name} table", "wrong type", where)
        unknown = sorted(set(params) - set(_PARAMS_TABLES))
        if unknown:
            raise ParameterError(unknown[0], params[unknown[0]], "tables "
                                 + ", ".join(_PARAMS_TABLES), "unknown table", where)
        for key in ("run", "testbed", "controller_model", "feel"):
            if key not in params:
                raise ParameterError(key, None, f"a [{key}] table in the log's params.toml",
                                     "missing table", where)
        run = from_toml_table(_RunTable, params["run"], file=where, prefix="run")
        config = params.get("controller_config", {})
        # a user's controller is not imported here (a log is read, never run, by reading
        # it: report, plot, inspect); its options are checked when it is built
        builtin = REGISTRY.get(run.controller)
        config_class = builtin.config_class() if builtin is not None and builtin.builtin \
            else None
        if config_class is not None:
            from_toml_table(config_class, config, file=where, prefix="controller_config")
        elif not isinstance(config, dict):
            raise ParameterError("controller_config", config, "a table", "wrong type", where)
        if not isinstance(params.get("controller", {}), dict):
            raise ParameterError("controller", params["controller"], "a table", "wrong type",
                                 where)
        try:
            feel = feel_profile_from_toml_table(params["feel"], file=where)
        except ParameterError as err:
            raise err.with_context(where, "feel") from None
        try:
            return cls(
                testbed=from_toml_table(Testbed, params["testbed"], file=where, prefix="testbed"),
                feel=feel,
                scenario=scenario_from_table(scenario, scenario_where or where),
                controller=run.controller,
                controller_config=untomlable(config),
                controller_model=from_toml_table(Testbed, params["controller_model"],
                                                 file=where, prefix="controller_model"),
                sensors=from_toml_table(SensorConfig, params.get("sensors", {}), file=where,
                                        prefix="sensors"),
                control_period=run.control_period, physics_step=run.physics_step,
                duration=run.duration)
        except ParameterError as err:
            raise (err if err.file else err.with_context(where)) from None


#: The tables of a log's params.toml (:meth:`RunSpec.to_tables`).
_PARAMS_TABLES = ("run", "testbed", "controller_model", "controller_config", "feel", "sensors",
                  "controller")


@dataclass(frozen=True)
class _RunTable:
    """The ``[run]`` table of a log's params.toml (ranges: :class:`RunSpec`)."""

    controller: str = option("controller spec: a built-in or plug-in name, FILE.py:Class or "
                             "module:Class")
    control_period: float = quantity("s", "control period", gt=0.0, le=0.1)
    physics_step: float = quantity("s", "physics step", gt=0.0, le=0.1)
    duration: float = quantity("s", "simulated time", ge=0.0, le=MAX_DURATION)

    def __post_init__(self) -> None:
        check_fields(self)
        check_spec_form(self.controller)


def spec_from_log(log) -> RunSpec:
    """The run specification attached to a log (``params.toml``, ``scenario.toml``).

    ``log``: a path or a :class:`~bbw_mj.logs.mcap.LogData`.  The attachments are
    checked as parameter files are (:meth:`RunSpec.from_tables`); an error names
    the log and the attachment, e.g. ``runs/a/run.mcap:params.toml``.
    """
    from bbw_mj.logs.mcap import LogData, read_log
    if not isinstance(log, LogData):     # a partial run's log (*.partial) is read as a stream
        log = read_log(log, stream=str(log).endswith(".partial"))
    where = f"{log.path}:params.toml"
    scenario_where = f"{log.path}:scenario.toml"
    params = parse_toml(log.attachment_text("params.toml"), where)
    scenario = parse_toml(log.attachment_text("scenario.toml"), scenario_where)
    return RunSpec.from_tables(params, scenario, where, scenario_where)


def controller_table(entry, controller) -> dict:
    """The ``[controller]`` table of a controller that is not a built-in: its identity
    (spec, source, target; file and sha256; entry point and distribution), its class and
    ``name``, its ``config`` (a dataclass or a dict) and a compiled controller's ``params``."""
    table = {"source": entry.source, **{k: v for k, v in entry.identity.items()
                                         if k != "canonical"}}
    cls = type(controller)
    table["class"] = (cls.__qualname__ if entry.source == "file"    # its module: the file
                      else f"{cls.__module__}.{cls.__qualname__}")
    table["name"] = str(getattr(controller, "name", ""))
    config = getattr(controller, "config", None)
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        table["parameters"] = tomlable(to_toml_table(config))
    elif isinstance(config, dict):
        table["parameters"] = tomlable({str(k): v for k, v in config.items()})
    params = getattr(controller, "params", None)
    if params is not None:
        try:
            table["params"] = [float(x) for x in params]
        except (TypeError, ValueError):
            pass
    return table


def controller_mismatch(params: dict, where: str = "the log") -> str | None:
    """A one-line warning when the controller file recorded in ``params`` (a log's
    params.toml table) differs from the file as it is now (None when it is the same or
    the controller is no file's)."""
    table = params.get("controller") if isinstance(params, dict) else None
    if not isinstance(table, dict) or not table.get("file") or not table.get("sha256"):
        return None
    from pathlib import Path
    path = Path(table["file"])
    if not path.is_file():
        if table.get("source") == "file":
            return f"the controller file {path} recorded in {where} is missing"
        return (f"the controller's module file {path} recorded in {where} is not there now: "
                f"{table.get('target')} is imported from where it is now")
    now = file_sha256(path)
    if now == table["sha256"]:
        return None
    return (f"the controller file {path} changed since {where} was written (sha256 "
            f"{table['sha256'][:12]}… then, {now[:12]}… now): the rerun runs the file as it is "
            "now")
