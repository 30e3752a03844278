"""Geometry sweeps: definition (TOML), cases, validation, resumable runner, results table.

A sweep varies dotted testbed fields (``geometry.r1``, ``cylinder.bore``, …)
over bounds, on a grid or a seeded Latin-hypercube sample, and runs every point
on every scenario.  Each *case* (one point on one scenario) is a pure function
of its inputs (:func:`evaluate_case`): the same case gives the same record,
bit for bit, in any process and on any executor.  The runner

1. validates every case first (field ranges, linkage over the travel, feel
   travel): an impossible geometry becomes an ``invalid`` record with the
   reason and is never simulated;
2. sends the valid cases to an executor (:mod:`bbw_mj.executors`) with
   ``submit``; a divergence or any other failure of a case becomes a
   ``diverged`` / ``error`` record and never stops the sweep;
3. writes each finished case atomically as ``cases/<hash>.json`` (write, fsync,
   rename), keyed by a SHA-256 of the case's complete inputs; a sweep started
   again skips every case whose record exists;
4. rebuilds the table from the records in case-id order (never in completion
   order): ``results.csv`` (and ``results.parquet`` with pyarrow), the ranking
   of the points, the metric maps and ranking plots, ``sweep.json`` (counts,
   timing) and ``sweep.toml`` (the definition, self-contained).

Two models evaluate a case: ``closed-loop`` (the MuJoCo simulation with the
controller, :func:`bbw_mj.sim.simulate`) and ``quasi-static`` (no simulation:
rigid-body inverse dynamics along the desired trajectory with incompressible
oil and the steady valve law, :func:`quasi_static_metrics`; milliseconds per
case, for screening).  The objective used for ranking and optimization is
:class:`Objective` (docs/geometry.md).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
from dataclasses import dataclass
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
from bbw_mj.params.scenarios import Scenario, load_scenario, scenario_from_table
from bbw_mj.params.testbed import Testbed, load_testbed, testbed_float_fields, testbed_from_table
from bbw_mj.params.toml import from_toml_table, read_toml, to_toml_table
from bbw_mj.studies.sweep.objective import Objective

#: Bumped when the record format or the evaluation changes: old records no longer match.
RECORD_VERSION = 2


#: Case statuses; every status but "ok" counts as failed.
STATUSES = ("ok", "invalid", "diverged", "error")


MODELS = ("closed-loop", "quasi-static")


SETTINGS = ("ideal", "realistic")


SWEEP_CONTROLLERS = ("feedback-linearization", "pid")


#: Most cases one sweep may define.
MAX_CASES = 1_000_000


class SweepError(BbwError):
    """A sweep could not be defined or run (not: a case failed, which is recorded)."""


# --------------------------------------------------------------------------------------
# Definition
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FieldRange:
    """One swept testbed field: dotted path, bounds (SI), grid points or values, scale."""

    path: str
    low: float
    high: float
    points: int | None = None            #: grid: number of values over [low, high]
    values: tuple[float, ...] = ()       #: grid: explicit values (override points)
    scale: str = "linear"                #: 'linear' or 'log' (grid spacing and LHS)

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

    def identity(self) -> dict:
        """The inputs that define the result (everything but where the log goes)."""
        d = dataclasses.asdict(self)
        d.pop("log_dir")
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
    """A complete sweep (see models/sweeps/example.toml for the file form)."""

    name: str
    base: Testbed
    fields: tuple[FieldRange, ...]
    scenarios: tuple[Scenario, ...]
    feel: FeelProfile
    method: str = "grid"                  #: 'grid' or 'lhs'
    n: int = 0                            #: lhs: number of points
    sample_seed: int = 1                  #: lhs seed
    controller: str = "feedback-linearization"
    setting: str = "ideal"
    model: str = "closed-loop"
    duration: float | None = None         #: s
    physics_step: float | None = None     #: s
    control_period: float = 1e-4          #: s
    seed: int = 1                         #: sensor-noise seed (realistic)
    objective: Objective = Objective()
    map_fields: tuple[str, ...] = ()      #: the two fields of the metric maps
    map_metrics: tuple[str, ...] = ()
    description: str = ""

    # -- sample -------------------------------------------------------------
    def points(self) -> list[tuple[float, ...]]:
        """The sample: one tuple of field values per point, in point order."""
        if self.method == "grid":
            return [tuple(p) for p in itertools.product(*(f.grid() for f in self.fields))]
        from scipy.stats import qmc
        u = qmc.LatinHypercube(d=len(self.fields),
                               **rng_keyword(qmc.LatinHypercube, self.sample_seed)).random(self.n)
        return [tuple(f.from_unit(float(x)) for f, x in zip(self.fields, row)) for row in u]

    def cases(self) -> list[Case]:
        """Every case, point-major: case_id = point_id·n_scenarios + scenario_index."""
        out = []
        paths = [f.path for f in self.fields]
        for pid, values in enumerate(self.points()):
            for si, sc in enumerate(self.scenarios):
                out.append(Case(len(out), pid, si, sc.name, tuple(zip(paths, values))))
        return out

    def task(self, case: Case, log_dir: str | Path | None = None) -> CaseTask:
        """The picklable inputs of one case."""
        return CaseTask(
            base=to_toml_table(self.base), changes=dict(case.values),
            feel=feel_profile_to_toml_table(self.feel),
            scenario=self.scenarios[case.scenario_index].to_table(),
            controller=self.controller, setting=self.setting, model=self.model,
            control_period=self.control_period, physics_step=self.physics_step,
            duration=self.duration, seed=self.seed,
            log_dir=None if log_dir is None else str(log_dir))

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


_TOP_KEYS = {"name", "description", "base", "feel", "scenarios", "controller", "setting",
             "model", "duration", "physics_step", "control_period", "seed", "sampling",
             "fields", "objective", "plots"}


def _resolve(value: str, folder: Path | None) -> str:
    """A path relative to the sweep file's folder; names (no suffix, no /) unchanged."""
    p = Path(value)
    looks_like_path = p.suffix != "" or os.sep in value or "/" in value
    if folder is not None and looks_like_path and not p.is_absolute():
        return str(folder / p)
    return value


def _number(table: dict, key: str, where, default=None, *, lo=None, hi=None,
            integer=False):
    v = table.get(key, default)
    if v is None:
        return None
    ok = (not isinstance(v, bool) and isinstance(v, int) if integer
          else not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v))
    if not ok or (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = f"{'' if lo is None else f'{lo:g} <= '}x{'' if hi is None else f' <= {hi:g}'}"
        raise ParameterError(key, v, ("an integer " if integer else "a number ") + rng,
                             None, where)
    return int(v) if integer else float(v)


def _choice(table: dict, key: str, choices, default, where, prefix: str = "") -> str:
    v = table.get(key, default)
    if v not in choices:
        raise ParameterError(prefix + key, v, "one of " + ", ".join(repr(c) for c in choices), None,
                             where)
    return v


def _field_range(t: Any, i: int, known: dict, where) -> FieldRange:
    prefix = f"fields[{i}]"
    if not isinstance(t, dict):
        raise ParameterError(prefix, t, "a table with path, low, high", "wrong type", where)
    unknown = sorted(set(t) - {"path", "low", "high", "points", "values", "scale"})
    if unknown:
        raise ParameterError(f"{prefix}.{unknown[0]}", t[unknown[0]],
                             "path, low, high, points, values, scale", "unknown field", where)
    path = t.get("path")
    if path not in known:
        raise ParameterError(f"{prefix}.path", path, "a float testbed field: "
                             + ", ".join(known), "not a sweepable field", where)
    scale = _choice(t, "scale", ("linear", "log"), "linear", where, prefix + ".")
    values = t.get("values", [])
    if not isinstance(values, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in values):
        raise ParameterError(f"{prefix}.values", values, "an array of finite numbers", None,
                             where)
    values = tuple(float(v) for v in values)
    if values:
        low = _number(t, "low", where, min(values))
        high = _number(t, "high", where, max(values))
    else:
        if "low" not in t or "high" not in t:
            raise ParameterError(f"{prefix}.low/high", None, "both bounds, SI units",
                                 "missing field", where)
        low, high = _number(t, "low", where), _number(t, "high", where)
    if not low < high and not (values and low == high):
        raise ParameterError(f"{prefix}.high", high, f"> low = {low:g}", "empty range", where)
    if scale == "log" and low <= 0:
        raise ParameterError(f"{prefix}.low", low, "> 0 for scale = 'log'", None, where)
    points = _number(t, "points", where, None, lo=1, hi=10000, integer=True)
    return FieldRange(path, low, high, points, values, scale)


def sweep_from_table(table: dict, where: str | Path | None = None,
                     folder: Path | None = None) -> SweepDefinition:
    """Build and check a sweep definition from a parsed TOML table."""
    if not isinstance(table, dict):
        raise ParameterError("<top level>", table, "a table", "wrong type", where)
    unknown = sorted(set(table) - _TOP_KEYS)
    if unknown:
        raise ParameterError(unknown[0], table[unknown[0]], ", ".join(sorted(_TOP_KEYS)),
                             "unknown field", where)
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
    known = testbed_float_fields()
    raw_fields = table.get("fields")
    if not isinstance(raw_fields, list) or not raw_fields:
        raise ParameterError("fields", raw_fields, "one or more [[fields]] tables", "missing",
                             where)
    fields = tuple(_field_range(t, i, known, where) for i, t in enumerate(raw_fields))
    paths = [f.path for f in fields]
    if len(set(paths)) != len(paths):
        raise ParameterError("fields", paths, "each field once", "duplicate field", where)
    sampling = table.get("sampling", {})
    if not isinstance(sampling, dict):
        raise ParameterError("sampling", sampling, "a table", "wrong type", where)
    method = _choice(sampling, "method", ("grid", "lhs"), "grid", where, "sampling.")
    n = _number(sampling, "n", where, 0, lo=0, hi=MAX_CASES, integer=True)
    sample_seed = _number(sampling, "seed", where, 1, lo=0, integer=True)
    extra = sorted(set(sampling) - {"method", "n", "seed"})
    if extra:
        raise ParameterError(f"sampling.{extra[0]}", sampling[extra[0]], "method, n, seed",
                             "unknown field", where)
    if method == "lhs" and n < 1:
        raise ParameterError("sampling.n", n, ">= 1 points for method = 'lhs'", None, where)
    if method == "grid":
        for f in fields:
            if not f.values and f.points is None:
                raise ParameterError(f"fields[{paths.index(f.path)}].points", None,
                                     "points >= 1 or values for method = 'grid'",
                                     "missing field", where)
        n_points = math.prod(len(f.grid()) for f in fields)
    else:
        n_points = n
    if n_points * len(scenarios) > MAX_CASES:
        raise ParameterError("fields", n_points * len(scenarios), f"<= {MAX_CASES} cases",
                             "too many cases", where)
    plots = table.get("plots", {})
    if not isinstance(plots, dict):
        raise ParameterError("plots", plots, "a table", "wrong type", where)
    map_fields = tuple(plots.get("map", paths[:2]))
    if any(p not in paths for p in map_fields) or len(map_fields) > 2:
        raise ParameterError("plots.map", list(map_fields), "one or two of the swept fields",
                             None, where)
    map_metrics = tuple(plots.get("metrics", ()))
    objective = from_toml_table(Objective, table.get("objective", {}), file=where,
                                prefix="objective")
    model = _choice(table, "model", MODELS, "closed-loop", where)
    d = SweepDefinition(
        name=str(table.get("name", Path(str(where)).stem if where else "sweep")),
        description=str(table.get("description", "")),
        base=base_tb, fields=fields, scenarios=scenarios, feel=feel_p, method=method, n=n,
        sample_seed=sample_seed,
        controller=_choice(table, "controller", SWEEP_CONTROLLERS, "feedback-linearization",
                           where),
        setting=_choice(table, "setting", SETTINGS, "ideal", where), model=model,
        duration=_number(table, "duration", where, None, lo=1e-6, hi=3600.0),
        physics_step=_number(table, "physics_step", where, None, lo=1e-8, hi=1e-3),
        control_period=_number(table, "control_period", where, 1e-4, lo=1e-6, hi=1.0),
        seed=_number(table, "seed", where, 1, lo=0, integer=True),
        objective=objective, map_fields=map_fields, map_metrics=map_metrics)
    if d.physics_step is not None:
        ratio = d.control_period / d.physics_step
        if abs(ratio - round(ratio)) > 1e-6 * ratio or ratio < 1 - 1e-9:
            raise ParameterError("control_period", d.control_period,
                                 f"a whole multiple of physics_step = {d.physics_step:g} s",
                                 None, where)
    return d


def load_sweep(path: str | Path) -> SweepDefinition:
    """Read a sweep definition; relative file names are relative to its folder."""
    path = Path(path)
    return sweep_from_table(read_toml(path), path, path.parent)
