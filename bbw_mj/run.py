"""One headless run: a complete, serializable specification and its execution.

A :class:`RunSpec` holds every input of a run (plant testbed, the controller's
own model, feel profile, scenario, controller name and configuration, sensors,
timing).  It serializes to the ``params.toml`` attached to each log and back,
so ``bbw-mj run --from LOG`` repeats a run bit for bit.  :func:`execute`
writes the MCAP log, ``summary.json`` and the review plots into a folder.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from .errors import ParameterError
from .feel_profile import FeelProfile, feel_profile_from_toml_table, feel_profile_to_toml_table
from .params import Testbed, testbed_from_table
from .scenarios import Scenario, scenario_from_table
from .sensors import SensorConfig
from .tomlio import from_toml_table, to_toml_table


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
        from .model import build_model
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
    from .mcap_log import LogError, read_log
    log = read_log(path)
    try:
        params = tomllib.loads(log.attachments["params.toml"].decode())
        scenario = tomllib.loads(log.attachments["scenario.toml"].decode())
    except KeyError as err:
        raise LogError(f"{path}: no {err.args[0]} attachment (not a bbw-mj run log)") from None
    return RunSpec.from_tables(params, scenario, f"{path}:params.toml")


@dataclass
class RunOutput:
    """What :func:`execute` wrote and measured."""

    folder: Path
    log: Path
    summary: Path
    plots: dict
    metrics: dict
    status: str
    message: str = ""


def execute(spec: RunSpec, out: str | Path, *, progress=None, plots: bool = True,
            argv=None, log_name: str = "run.mcap") -> RunOutput:
    """Run ``spec``; write ``run.mcap``, ``summary.json`` and the plots into ``out``.

    Without plots no arrays are kept (memory flat in the run's length); the
    plots can be made later from the log (``bbw-mj plot``).

    On a divergence the log is finished with the diagnostic and ``summary.json``
    records it; the :class:`SimulationDiverged` is then re-raised.
    """
    from .errors import SimulationDiverged
    from .mcap_log import McapSink, provenance
    from .metrics import compute_metrics
    from .model import model_xml
    from .sim import CHANNELS, simulate

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    params, scenario_table = spec.to_tables()
    attachments = {
        "model.xml": ("application/xml", model_xml(spec.testbed, scene=False,
                                                   timestep=params["run"]["physics_step"]).encode()),
        "params.toml": ("application/toml", tomli_w.dumps(params).encode()),
        "scenario.toml": ("application/toml", tomli_w.dumps(scenario_table).encode()),
    }
    log_path = out / log_name
    sink = McapSink(log_path, units=CHANNELS, attachments=attachments,
                    metadata=provenance(spec.sensors.seed, argv))
    sinks = [sink] + ([progress] if progress is not None else [])
    status, message, metrics = "ok", "", {}
    result = None
    try:
        result = simulate(spec.testbed, spec.feel, spec.scenario, spec.build_controller(),
                          control_period=spec.control_period, physics_step=spec.physics_step,
                          sensors=spec.sensors, duration=spec.duration,
                          controller_testbed=spec.controller_model, sinks=sinks,
                          record=plots)
        metrics = compute_metrics(result, spec.feel)
    except SimulationDiverged as err:
        status, message = "diverged", str(err)
        raise
    finally:
        summary = {"status": status, "message": message, "log": str(log_path),
                   "metrics": metrics, "run": params["run"],
                   "testbed": spec.testbed.name, "feel": spec.feel.name,
                   "scenario": spec.scenario.name,
                   "warnings": result.warnings if result is not None else {}}
        (out / "summary.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    written = {}
    if plots and result is not None:
        from .plots import review_plots
        written = review_plots(result.channels, spec.feel, out,
                               title=f"{spec.scenario.name}, {spec.controller}")
    return RunOutput(out, log_path, out / "summary.json", written, metrics, status, message)


def _json_default(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return str(x)
