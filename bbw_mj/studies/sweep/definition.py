"""A sweep's definition: its TOML form, its validation, and the cases it defines.

A sweep varies dotted testbed fields (``geometry.r1``, ``cylinder.bore``, …)
over bounds, on a grid or a seeded Latin-hypercube sample, and runs every point
on every scenario.  :func:`load_sweep` / :func:`sweep_from_table` read and check
a definition (models/sweeps/example.toml; docs/geometry.md): the top-level
options (:class:`SweepOptions`), the ``[sampling]`` table (:class:`Sampling`),
each ``[[fields]]`` table (:class:`FieldRange`), ``[plots]``
(:class:`PlotOptions`) and ``[objective]`` are declared like the parameter
files, with units and ranges (:mod:`bbw_mj.params.fields`), and built with
:func:`bbw_mj.params.toml.from_toml_table`, so every error names the file and
the field.  :class:`SweepDefinition` is the checked result; its
:meth:`~SweepDefinition.cases` are the (point, scenario) pairs and
:meth:`~SweepDefinition.task` gives the picklable inputs of one case
(:class:`CaseTask`, hashed for resuming).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bbw_mj.errors import BbwError, ParameterError
from bbw_mj.feel.profile import (
    FeelProfile,
    feel_profile_from_toml_table,
    feel_profile_to_toml_table,
    load_feel_profile,
)
from bbw_mj.loop.timing import LoopTiming
from bbw_mj.params.fields import check_fields, option, quantity, safe_name, slug
from bbw_mj.params.files import is_builtin_name
from bbw_mj.params.presets import SETTINGS
from bbw_mj.params.scenarios import Scenario, load_scenario, scenario_from_table
from bbw_mj.params.testbed import (
    Testbed,
    load_testbed,
    testbed_float_fields,
    testbed_from_table,
)
from bbw_mj.params.toml import from_toml_table, read_toml, to_toml_table
from bbw_mj.studies.sweep.objective import Objective
from bbw_mj.controllers.registry import (
    DEFAULT_CONTROLLER,
    check_options,
    closed_loop_entry,
    is_file_spec,
)

#: Bumped when the record format or the evaluation changes: old records no longer match.
RECORD_VERSION = 2


#: Case statuses; every status but "ok" counts as failed.
STATUSES = ("ok", "invalid", "diverged", "error")


MODELS = ("closed-loop", "quasi-static")


#: Most cases one sweep may define.
MAX_CASES = 1_000_000


class SweepError(BbwError):
    """A sweep could not be defined or run (not: a case failed, which is recorded)."""


# --------------------------------------------------------------------------------------
# The tables of a definition file
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepOptions:
    """The top-level options of a sweep file (keys of the same names)."""

    name: str | None = option("name of the sweep (omitted: the file's stem)", default=None)
    description: str = option("free text", default="")
    controller: str = option("the closed-loop controller: a built-in or plug-in name, "
                             "FILE.py:Class (relative to the sweep file) or module:Class",
                             default=DEFAULT_CONTROLLER)
    setting: str = option("ideal or realistic plant, model and sensors (docs/control.md)",
                          choices=SETTINGS, default="ideal")
    model: str = option("closed-loop (MuJoCo simulation) or quasi-static (no simulation)",
                        choices=MODELS, default="closed-loop")
    duration: float | None = quantity("s", "of each scenario (omitted: the scenario's length)",
                                      ge=1e-6, le=3600.0, default=None)
    physics_step: float | None = quantity("s", "physics step (omitted: the model's default)",
                                          ge=1e-8, le=1e-3, default=None)
    control_period: float = quantity("s", "control period, a whole multiple of physics_step",
                                     ge=1e-6, le=1.0, default=1e-4)
    seed: int = option("sensor-noise seed of the realistic setting", ge=0, default=1)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Sampling:
    """The ``[sampling]`` table: which points of the fields' ranges are run."""

    method: str = option("grid: every combination of the fields' values; lhs: a Latin "
                         "hypercube of n points", choices=("grid", "lhs"), default="grid")
    n: int = option("lhs: number of points", ge=0, le=MAX_CASES, default=0)
    seed: int = option("lhs: seed of the sample", ge=0, default=1)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class PlotOptions:
    """The ``[plots]`` table: the metric maps of a sweep."""

    map: tuple[str, ...] | None = option("the one or two swept fields of the maps "
                                         "(omitted: the first two)", default=None)
    metrics: tuple[str, ...] = option("metrics (columns) to map", default=())


_OPTIONS, _SAMPLING = SweepOptions(), Sampling()

#: Every top-level key of a sweep file.
_TOP_KEYS = ({f.name for f in dataclasses.fields(SweepOptions)}
             | {"base", "feel", "scenarios", "sampling", "fields", "objective", "plots",
                "controller_options"})


@dataclass(frozen=True)
class FieldRange:
    """One swept testbed field: dotted path, bounds (SI), grid points or values, scale."""

    path: str = option("a float testbed field, dotted (geometry.r1, cylinder.bore, ...)",
                       choices=tuple(testbed_float_fields()))
    low: float | None = quantity("", "lower bound, the field's SI unit (omitted with values: "
                                 "their minimum)", default=None)
    high: float | None = quantity("", "upper bound, the field's SI unit (omitted with values: "
                                  "their maximum)", default=None)
    points: int | None = option("grid: number of values over [low, high]", ge=1, le=10000,
                                default=None)
    values: tuple[float, ...] = option("grid: explicit values (override points)", default=())
    scale: str = option("grid spacing and LHS strata", choices=("linear", "log"),
                        default="linear")

    def __post_init__(self) -> None:
        check_fields(self)
        if not all(math.isfinite(v) for v in self.values):
            raise ParameterError("values", list(self.values), "an array of finite numbers")
        if self.low is None or self.high is None:
            if not self.values:
                raise ParameterError("low/high", None, "both bounds, SI units", "missing field")
            object.__setattr__(self, "low", min(self.values) if self.low is None else self.low)
            object.__setattr__(self, "high", max(self.values) if self.high is None else self.high)
        low, high = self.low, self.high
        if not low < high and not (self.values and low == high):
            raise ParameterError("high", high, f"> low = {low:g}", "empty range")
        if self.scale == "log" and low <= 0:
            raise ParameterError("low", low, "> 0 for scale = 'log'")

    def grid(self) -> tuple[float, ...]:
        """The grid values of this field."""
        if self.values:
            return self.values
        n = self.points or 1
        if n == 1:
            return (self.low,)
        if self.scale == "log":
            return tuple(float(v) for v in np.geomspace(self.low, self.high, n))
        return tuple(float(v) for v in np.linspace(self.low, self.high, n))

    def from_unit(self, u: float) -> float:
        """Map u in [0, 1] onto [low, high] (geometrically for 'log')."""
        if self.scale == "log":
            return float(math.exp(math.log(self.low) + u * (math.log(self.high)
                                                             - math.log(self.low))))
        return float(self.low + u * (self.high - self.low))

    def to_table(self) -> dict:
        t: dict[str, Any] = {"path": self.path, "low": self.low, "high": self.high,
                             "scale": self.scale}
        if self.values:
            t["values"] = list(self.values)
        elif self.points is not None:
            t["points"] = self.points
        return t


def rng_keyword(fn, seed: int) -> dict:
    """``{"rng": Generator}`` for scipy >= 1.15, else ``{"seed": Generator}`` (same stream)."""
    import inspect
    key = "rng" if "rng" in inspect.signature(fn).parameters else "seed"
    return {key: np.random.default_rng(seed)}


@dataclass(frozen=True)
class Case:
    """One point of the sample on one scenario."""

    case_id: int                              #: position in the sweep, point-major
    point_id: int                             #: index of the point in the sample
    scenario_index: int
    scenario: str                             #: the scenario's name
    values: tuple[tuple[str, float], ...]     #: (field path, value) in field order


@dataclass(frozen=True)
class CaseTask:
    """Every input of one case, as plain tables (picklable; hashed for resume)."""

    base: dict                  #: the base testbed's TOML table
    changes: dict               #: field path → value
    feel: dict                  #: feel-profile table
    scenario: dict              #: scenario table
    controller: str
    setting: str
    model: str
    control_period: float       #: s
    physics_step: float | None  #: s (None: the model's default)
    duration: float | None      #: s (None: the scenario's)
    seed: int                   #: sensor-noise seed (realistic setting)
    log_dir: str | None = None  #: write an MCAP log of the run there (closed loop)
    controller_options: dict = field(default_factory=dict)   #: the definition's
    controller_sha256: str | None = None   #: of a file or module controller's source file

    def identity(self) -> dict:
        """The inputs that define the result (everything but where the log goes); the
        controller's options and source hash only where there are any (a built-in's
        cases keep their hashes)."""
        d = dataclasses.asdict(self)
        d.pop("log_dir")
        if not d["controller_options"]:
            d.pop("controller_options")
        if d["controller_sha256"] is None:
            d.pop("controller_sha256")
        d["record_version"] = RECORD_VERSION
        return d

    @property
    def case_hash(self) -> str:
        """SHA-256 (hex) of the canonical JSON of :meth:`identity`."""
        text = json.dumps(self.identity(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def duration_s(self) -> float:
        return self.duration if self.duration is not None else float(self.scenario["duration"])


@dataclass(frozen=True)
class SweepDefinition:
    """A complete, checked sweep (the file form: models/sweeps/example.toml).

    The defaults are those of :class:`SweepOptions` and :class:`Sampling`.
    """

    name: str
    base: Testbed
    fields: tuple[FieldRange, ...]
    scenarios: tuple[Scenario, ...]
    feel: FeelProfile
    method: str = _SAMPLING.method                  #: 'grid' or 'lhs'
    n: int = _SAMPLING.n                            #: lhs: number of points
    sample_seed: int = _SAMPLING.seed               #: lhs seed
    controller: str = _OPTIONS.controller
    setting: str = _OPTIONS.setting
    model: str = _OPTIONS.model
    duration: float | None = _OPTIONS.duration      #: s
    physics_step: float | None = _OPTIONS.physics_step  #: s
    control_period: float = _OPTIONS.control_period  #: s
    seed: int = _OPTIONS.seed                       #: sensor-noise seed (realistic)
    objective: Objective = Objective()
    map_fields: tuple[str, ...] = ()                #: the two fields of the metric maps
    map_metrics: tuple[str, ...] = ()
    description: str = _OPTIONS.description
    controller_options: dict = field(default_factory=dict)   #: over the registry's

    @property
    def controller_sha256(self) -> str | None:
        """SHA-256 of the controller's source file (a file or module spec), else None."""
        return closed_loop_entry(self.controller).identity.get("sha256")

    def __post_init__(self) -> None:
        safe_name(self.name, "name")     # the default output folder is runs/sweep-NAME

    # -- sample -------------------------------------------------------------
    def points(self) -> list[tuple[float, ...]]:
        """The sample: one tuple of field values per point, in point order."""
        return list(self.iter_points())

    def iter_points(self):
        """The points one at a time (a grid is never built whole; a Latin hypercube's unit
        sample is one array of n × fields floats)."""
        if self.method == "grid":
            for p in itertools.product(*(f.grid() for f in self.fields)):
                yield tuple(p)
            return
        from scipy.stats import qmc
        u = qmc.LatinHypercube(d=len(self.fields),
                               **rng_keyword(qmc.LatinHypercube, self.sample_seed)).random(self.n)
        for row in u:
            yield tuple(f.from_unit(float(x)) for f, x in zip(self.fields, row))

    @property
    def n_points(self) -> int:
        return math.prod(len(f.grid()) for f in self.fields) if self.method == "grid" \
            else self.n

    @property
    def n_cases(self) -> int:
        return self.n_points * len(self.scenarios)

    def cases(self) -> list[Case]:
        """Every case, point-major: case_id = point_id·n_scenarios + scenario_index."""
        return list(self.iter_cases())

    def iter_cases(self):
        """The cases of :meth:`cases` one at a time (a sweep's cases are a stream)."""
        paths = [f.path for f in self.fields]
        k = 0
        for pid, values in enumerate(self.iter_points()):
            for si, sc in enumerate(self.scenarios):
                yield Case(k, pid, si, sc.name, tuple(zip(paths, values)))
                k += 1

    def task(self, case: Case, log_dir: str | Path | None = None) -> CaseTask:
        """The picklable inputs of one case."""
        return CaseTask(
            base=to_toml_table(self.base), changes=dict(case.values),
            feel=feel_profile_to_toml_table(self.feel),
            scenario=self.scenarios[case.scenario_index].to_table(),
            controller=self.controller, setting=self.setting, model=self.model,
            control_period=self.control_period, physics_step=self.physics_step,
            duration=self.duration, seed=self.seed,
            log_dir=None if log_dir is None else str(log_dir),
            controller_options=dict(self.controller_options),
            controller_sha256=self.controller_sha256)

    def point_tasks(self, values, log_dir: str | Path | None = None) -> list[CaseTask]:
        """The tasks of one point (field values in field order) on every scenario."""
        vals = tuple(zip((f.path for f in self.fields), (float(v) for v in values)))
        return [self.task(Case(i, 0, i, sc.name, vals), log_dir)
                for i, sc in enumerate(self.scenarios)]

    # -- file -----------------------------------------------------------------
    def to_table(self) -> dict:
        """A self-contained TOML table: base testbed, feel and scenarios inline."""
        t: dict[str, Any] = {"name": self.name, "description": self.description,
                             "controller": self.controller, "setting": self.setting,
                             "model": self.model, "control_period": self.control_period,
                             "seed": self.seed}
        if self.duration is not None:
            t["duration"] = self.duration
        if self.physics_step is not None:
            t["physics_step"] = self.physics_step
        if self.controller_options:
            t["controller_options"] = dict(self.controller_options)
        t["sampling"] = {"method": self.method, "seed": self.sample_seed}
        if self.method == "lhs":
            t["sampling"]["n"] = self.n
        t["fields"] = [f.to_table() for f in self.fields]
        t["objective"] = to_toml_table(self.objective)
        if self.map_fields or self.map_metrics:
            t["plots"] = {"map": list(self.map_fields), "metrics": list(self.map_metrics)}
        t["base"] = to_toml_table(self.base)
        t["feel"] = feel_profile_to_toml_table(self.feel)
        t["scenarios"] = [s.to_table() for s in self.scenarios]
        return t


# --------------------------------------------------------------------------------------
# Reading a definition
# --------------------------------------------------------------------------------------
def _resolve(value: str, folder: Path | None) -> str:
    """A path relative to the sweep file's folder; built-in names
    (:func:`bbw_mj.params.files.is_builtin_name`) unchanged."""
    p = Path(value)
    if folder is not None and not is_builtin_name(value) and not p.is_absolute():
        return str(folder / p)
    return value


def sweep_from_table(table: dict, where: str | Path | None = None,
                     folder: Path | None = None) -> SweepDefinition:
    """Build and check a sweep definition from a parsed TOML table.

    ``where`` (the file) is named in every error; relative file names of the base
    testbed, feel and scenarios are resolved against ``folder``.
    """
    if not isinstance(table, dict):
        raise ParameterError("<top level>", table, "a table", "wrong type", where)
    unknown = sorted(set(table) - _TOP_KEYS)
    if unknown:
        raise ParameterError(unknown[0], table[unknown[0]], ", ".join(sorted(_TOP_KEYS)),
                             "unknown field", where)
    opts = from_toml_table(SweepOptions, {f.name: table[f.name]
                                          for f in dataclasses.fields(SweepOptions)
                                          if f.name in table}, file=where)
    if opts.physics_step is not None:
        try:
            LoopTiming(opts.physics_step, opts.control_period)
        except ParameterError as err:
            raise err.with_context(where) from None
    controller = opts.controller
    if is_file_spec(controller):
        path, _, attr = controller.rpartition(":")
        if folder is not None and not Path(path).expanduser().is_absolute():
            controller = f"{folder / path}:{attr}"
    controller_options = table.get("controller_options", {})
    if not isinstance(controller_options, dict):
        raise ParameterError("controller_options", controller_options, "a table of the "
                             "controller's options", "wrong type", where)
    try:
        controller = closed_loop_entry(controller).identity.get("canonical", controller)
        check_options(controller, controller_options, "controller_options")
    except ParameterError as err:
        raise (err if err.file else err.with_context(where)) from None
    base = table.get("base", "reference")
    base_tb = testbed_from_table(base, str(where)) if isinstance(base, dict) else \
        load_testbed(_resolve(str(base), folder))
    feel = table.get("feel", "conventional")
    feel_p = feel_profile_from_toml_table(feel, file=where) if isinstance(feel, dict) else \
        load_feel_profile(_resolve(str(feel), folder))
    scen = table.get("scenarios", ["fast-apply"])
    if isinstance(scen, (str, dict)):
        scen = [scen]
    if not isinstance(scen, list) or not scen:
        raise ParameterError("scenarios", scen, "a non-empty array of names, files or tables",
                             None, where)
    scenarios = tuple(scenario_from_table(s, where) if isinstance(s, dict)
                      else load_scenario(_resolve(str(s), folder)) for s in scen)
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        raise ParameterError("scenarios", names, "distinct scenario names", "duplicate", where)
    raw_fields = table.get("fields")
    if not isinstance(raw_fields, list) or not raw_fields:
        raise ParameterError("fields", raw_fields, "one or more [[fields]] tables", "missing",
                             where)
    fields = tuple(from_toml_table(FieldRange, t, file=where, prefix=f"fields[{i}]")
                   for i, t in enumerate(raw_fields))
    paths = [f.path for f in fields]
    if len(set(paths)) != len(paths):
        raise ParameterError("fields", paths, "each field once", "duplicate field", where)
    sampling = from_toml_table(Sampling, table.get("sampling", {}), file=where,
                               prefix="sampling")
    if sampling.method == "lhs" and sampling.n < 1:
        raise ParameterError("sampling.n", sampling.n, ">= 1 points for method = 'lhs'", None,
                             where)
    if sampling.method == "grid":
        for i, f in enumerate(fields):
            if not f.values and f.points is None:
                raise ParameterError(f"fields[{i}].points", None,
                                     "points >= 1 or values for method = 'grid'",
                                     "missing field", where)
        n_points = math.prod(len(f.grid()) for f in fields)
    else:
        n_points = sampling.n
    if n_points * len(scenarios) > MAX_CASES:
        raise ParameterError("fields", n_points * len(scenarios), f"<= {MAX_CASES} cases",
                             "too many cases", where)
    plots = from_toml_table(PlotOptions, table.get("plots", {}), file=where, prefix="plots")
    map_fields = tuple(paths[:2]) if plots.map is None else plots.map
    if any(p not in paths for p in map_fields) or len(map_fields) > 2:
        raise ParameterError("plots.map", list(map_fields), "one or two of the swept fields",
                             None, where)
    objective = from_toml_table(Objective, table.get("objective", {}), file=where,
                                prefix="objective")
    # The name becomes the default output folder runs/sweep-NAME: one safe path component.
    name = safe_name(opts.name, "name", where) if opts.name is not None else \
        safe_name(slug(Path(str(where)).stem) if where else "sweep", "name", where)
    return SweepDefinition(
        name=name,
        description=opts.description, base=base_tb, fields=fields, scenarios=scenarios,
        feel=feel_p, method=sampling.method, n=sampling.n, sample_seed=sampling.seed,
        controller=controller, setting=opts.setting, model=opts.model,
        duration=opts.duration, physics_step=opts.physics_step,
        control_period=opts.control_period, seed=opts.seed, objective=objective,
        map_fields=map_fields, map_metrics=plots.metrics,
        controller_options=dict(controller_options))


def load_sweep(path: str | Path) -> SweepDefinition:
    """Read a sweep definition; relative file names are relative to its folder."""
    path = Path(path)
    return sweep_from_table(read_toml(path), path, path.parent)


class TaskFactory:
    """The tasks of a definition's cases and their hashes, fast: the base testbed's, the
    feel's and each scenario's tables are made once and shared, and a case's hash is the
    SHA-256 of its identity's canonical JSON put together from the constant text around
    ``changes`` (the same bytes as :attr:`CaseTask.case_hash`, which tests check)."""

    _MARK = "\u0000changes\u0000"

    def __init__(self, definition: SweepDefinition):
        self.d = definition
        self.sha256 = definition.controller_sha256
        base, feel = to_toml_table(definition.base), feel_profile_to_toml_table(definition.feel)
        self.tables = [(base, feel, sc.to_table()) for sc in definition.scenarios]
        self.around = []
        for base, feel, scen in self.tables:
            probe = dataclasses.replace(self._task(base, feel, scen, {}), changes=self._MARK)
            text = json.dumps(probe.identity(), sort_keys=True, separators=(",", ":"))
            head, sep, tail = text.partition(json.dumps(self._MARK))
            assert sep and self._MARK not in tail
            self.around.append((head.encode(), tail.encode()))

    def _task(self, base, feel, scen, changes, log_dir=None) -> CaseTask:
        d = self.d
        return CaseTask(base=base, changes=changes, feel=feel, scenario=scen,
                        controller=d.controller, setting=d.setting, model=d.model,
                        control_period=d.control_period, physics_step=d.physics_step,
                        duration=d.duration, seed=d.seed,
                        log_dir=None if log_dir is None else str(log_dir),
                        controller_options=dict(d.controller_options),
                        controller_sha256=self.sha256)

    def task(self, case: Case, log_dir: str | Path | None = None) -> CaseTask:
        """:meth:`SweepDefinition.task` of ``case`` (its tables shared with the others)."""
        return self._task(*self.tables[case.scenario_index], dict(case.values), log_dir)

    def case_hash(self, case: Case) -> str:
        head, tail = self.around[case.scenario_index]
        changes = json.dumps(dict(case.values), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(head + changes.encode() + tail).hexdigest()
