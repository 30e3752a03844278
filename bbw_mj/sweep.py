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

import csv
import dataclasses
import hashlib
import io
import itertools
import json
import math
import os
import time
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import BbwError, ParameterError, SimulationDiverged
from .feel_profile import (FeelProfile, feel_profile_from_toml_table, feel_profile_to_toml_table,
                           load_feel_profile)
from .params import Testbed, load_testbed, testbed_from_table
from .scenarios import Scenario, load_scenario, scenario_from_table
from .tomlio import check_fields, from_toml_table, quantity, read_toml, to_toml_table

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
# Objective
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Objective:
    """Weighted objective of a case, dimensionless (lower is better; docs/geometry.md).

    J = error_weight·e/error_scale + pressure_weight·p/p_S + saturation_weight·t_sat/T
    + valve_weight·|U| + ratio_weight·½·[(ρ0/ρ0* − 1)² + (ρ1/ρ1* − 1)²]

    with e the peak piston tracking error (m; left out where the model has none:
    quasi-static), p the peak chamber pressure (Pa), p_S the supply pressure, t_sat
    the time the valve command saturates (s), T the case's duration (s), |U| the
    peak valve command (the required one in quasi-static: may exceed 1), and ρ0, ρ1
    the pedal ratio at rest and at full travel against the targets ρ0*, ρ1*.  A
    failed case, or a non-finite J, scores ``penalty``.  A point's J is the mean of
    its scenarios' (``penalty`` if any of them failed).
    """

    error_weight: float = quantity("1", "weight of the peak tracking error", ge=0.0, le=1e6,
                                   default=1.0)
    error_scale: float = quantity("m", "tracking error worth one unit of J", gt=0.0, le=1.0,
                                  default=1e-4)
    pressure_weight: float = quantity("1", "weight of peak chamber pressure / p_supply",
                                      ge=0.0, le=1e6, default=1.0)
    saturation_weight: float = quantity("1", "weight of saturated time / duration",
                                        ge=0.0, le=1e6, default=1.0)
    valve_weight: float = quantity("1", "weight of the peak |valve command|", ge=0.0, le=1e6,
                                   default=0.0)
    ratio_weight: float = quantity("1", "weight of the pedal-ratio deviation from the targets",
                                   ge=0.0, le=1e6, default=0.0)
    ratio_rest: float = quantity("1", "target pedal ratio at rest ρ0*", gt=0.0, le=100.0,
                                 default=4.0)
    ratio_full: float = quantity("1", "target pedal ratio at full travel ρ1*", gt=0.0,
                                 le=100.0, default=5.0)
    penalty: float = quantity("1", "J of an invalid or failed case (above any feasible J)",
                              gt=0.0, le=1e12, default=1e3)

    def __post_init__(self) -> None:
        check_fields(self)

    def terms(self, metrics: dict, figures: dict, p_supply_Pa: float,
              duration_s: float) -> dict[str, float]:
        """The weighted terms of J for one case (metrics and linkage figures)."""
        e = metrics.get("peak_piston_error_m", math.nan)
        p = max(metrics.get("p1_max_Pa", math.nan), metrics.get("p2_max_Pa", math.nan))
        out = {
            "error": 0.0 if math.isnan(e) else self.error_weight * e / self.error_scale,
            "pressure": self.pressure_weight * p / p_supply_Pa,
            "saturation": self.saturation_weight * metrics.get("saturation_time_s", math.nan)
            / duration_s,
            "valve": self.valve_weight * metrics.get("peak_valve_command", math.nan)
            if self.valve_weight else 0.0,
            "ratio": 0.0,
        }
        if self.ratio_weight:
            r0 = figures.get("pedal_ratio_rest", math.nan) / self.ratio_rest - 1.0
            r1 = figures.get("pedal_ratio_full", math.nan) / self.ratio_full - 1.0
            out["ratio"] = self.ratio_weight * 0.5 * (r0 * r0 + r1 * r1)
        return out

    def case_value(self, status: str, metrics: dict, figures: dict, p_supply_Pa: float,
                   duration_s: float) -> float:
        """J of one case (``penalty`` unless status is 'ok' and J is finite)."""
        if status != "ok":
            return self.penalty
        j = math.fsum(self.terms(metrics, figures, p_supply_Pa, duration_s).values())
        return j if math.isfinite(j) else self.penalty

    def point_value(self, case_values) -> float:
        """J of a point: the mean over its scenarios, or ``penalty`` if one failed."""
        vals = list(case_values)
        if not vals or any(v >= self.penalty for v in vals):
            return self.penalty
        return math.fsum(vals) / len(vals)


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


def testbed_float_fields() -> dict[str, str]:
    """Dotted paths of every float field of a testbed → unit (the sweepable fields)."""
    out = {}
    hints = typing.get_type_hints(Testbed)
    for f in dataclasses.fields(Testbed):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            sub_hints = typing.get_type_hints(tp)
            for g in dataclasses.fields(tp):
                if sub_hints[g.name] is float:
                    out[f"{f.name}.{g.name}"] = g.metadata.get("unit", "")
    return out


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


# --------------------------------------------------------------------------------------
# One case
# --------------------------------------------------------------------------------------
_CACHE: dict[str, Any] = {}


def _cached(kind: str, table: dict, build):
    key = kind + json.dumps(table, sort_keys=True)
    obj = _CACHE.get(key)
    if obj is None:
        if len(_CACHE) > 64:
            _CACHE.clear()
        obj = _CACHE[key] = build(table)
    return obj


def linkage_figures(testbed: Testbed, samples: int = 501) -> dict[str, float]:
    """Kinematic figures of a testbed over its pad travel [0, travel_max] (SI)."""
    from .kinematics import LeverKinematics
    kin = LeverKinematics.from_testbed(testbed)
    g, c = testbed.geometry, testbed.cylinder
    phi = np.linspace(0.0, g.phi_max, samples)
    ratio = kin.pedal_ratio(phi)
    s_k = kin.piston_position(phi)
    cx, cz = kin.mount
    return {
        "pedal_ratio_rest": float(ratio[0]),
        "pedal_ratio_mid": float(kin.pedal_ratio(0.5 * g.phi_max)),
        "pedal_ratio_full": float(ratio[-1]),
        "pedal_ratio_min": float(ratio.min()), "pedal_ratio_max": float(ratio.max()),
        "stroke_used_m": float(s_k.max() - s_k.min()),
        "stroke_margin_m": float(min(s_k.min(), c.stroke - s_k.max())),
        "mount_x_m": float(cx), "mount_z_m": float(cz),
        "closed_length_m": float(kin.closed_length),
        "A1_m2": float(c.A1), "A2_m2": float(c.A2),
    }


FIGURE_KEYS = ("pedal_ratio_rest", "pedal_ratio_mid", "pedal_ratio_full", "pedal_ratio_min",
               "pedal_ratio_max", "stroke_used_m", "stroke_margin_m", "mount_x_m", "mount_z_m",
               "closed_length_m", "A1_m2", "A2_m2")


def check_case(task: CaseTask) -> tuple[Testbed | None, FeelProfile | None, dict | None]:
    """Validate a case without simulating: (testbed, feel, None) or (None, None, record)."""
    try:
        base = _cached("testbed", task.base, testbed_from_table)
        feel = _cached("feel", task.feel, feel_profile_from_toml_table)
        testbed = base.replace(**task.changes)
        if feel.s_max > testbed.geometry.travel_max + 1e-12:
            raise ParameterError("feel.s_max", feel.s_max,
                                 f"<= geometry.travel_max = {testbed.geometry.travel_max:g} m",
                                 f"profile '{feel.name}' needs more travel than the "
                                 "testbed serves")
        return testbed, feel, None
    except ParameterError as err:
        return None, None, _record(task, "invalid", str(err), {}, {}, None, 0.0)


def _record(task: CaseTask, status, reason, figures, metrics, log, wall) -> dict:
    rec = {"hash": task.case_hash, "status": status, "reason": reason, "figures": figures,
           "metrics": metrics, "log": log, "wall_s": wall}
    return json.loads(json.dumps(rec))      # exactly what a reread record holds


def run_spec_for(testbed: Testbed, feel: FeelProfile, scenario: Scenario, *,
                 controller: str = "feedback-linearization", setting: str = "ideal",
                 control_period: float = 1e-4, physics_step: float | None = None,
                 duration: float | None = None, seed: int = 1):
    """The :class:`~bbw_mj.run.RunSpec` of a closed-loop case, as ``bbw-mj run`` builds it
    (the realistic setting of :mod:`bbw_mj.presets`; a known spool lag compensated)."""
    from . import presets
    from .run import RunSpec
    from .sensors import SensorConfig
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


def evaluate_case(task: CaseTask) -> dict:
    """Run one case; return its record (never raises for a failing case).

    The record: hash, status ('ok', 'invalid', 'diverged', 'error'), reason,
    figures (:func:`linkage_figures`), metrics (SI, keys of :mod:`bbw_mj.metrics`),
    log (MCAP path or None) and wall_s (the only field that is not a pure function
    of the inputs; it is kept out of the results table).
    """
    t0 = time.perf_counter()
    testbed, feel, invalid = check_case(task)
    if invalid is not None:
        return invalid
    figures = linkage_figures(testbed)
    log = None
    try:
        scenario = _cached("scenario", task.scenario, scenario_from_table)
        if task.model == "quasi-static":
            metrics = quasi_static_metrics(testbed, feel, scenario, duration=task.duration_s,
                                           control_period=task.control_period)
        else:
            spec = run_spec_for(testbed, feel, scenario, controller=task.controller,
                                setting=task.setting, control_period=task.control_period,
                                physics_step=task.physics_step, duration=task.duration,
                                seed=task.seed)
            if task.log_dir is not None:
                from .run import execute
                # The log names the case, not the worker's command line: a case's
                # log is the same file whichever executor ran it.
                out = execute(spec, task.log_dir, plots=False,
                              argv=["bbw-mj", "sweep", "case", task.case_hash])
                metrics, log = out.metrics, str(out.log)
            else:
                from .sim import simulate
                result = simulate(spec.testbed, spec.feel, spec.scenario,
                                  spec.build_controller(), control_period=spec.control_period,
                                  physics_step=spec.physics_step, sensors=spec.sensors,
                                  duration=spec.duration, controller_testbed=spec.controller_model,
                                  record=False)
                metrics = result.metrics
        status, reason = "ok", ""
    except SimulationDiverged as err:
        status, reason, metrics = "diverged", str(err), {}
        if task.log_dir is not None:
            log = str(Path(task.log_dir) / "run.mcap")
    except ParameterError as err:
        status, reason, metrics = "invalid", str(err), {}
    except Exception as err:  # noqa: BLE001 - a failing case is recorded, never fatal
        status, reason, metrics = "error", f"{type(err).__name__}: {err}", {}
    return _record(task, status, reason, figures, metrics, log, time.perf_counter() - t0)


# --------------------------------------------------------------------------------------
# Quasi-static model
# --------------------------------------------------------------------------------------
def _pad_trajectory(feel: FeelProfile, scenario: Scenario, duration: float, period: float):
    """(t, F, s, ṡ, s̈): the desired pad motion of eq. (1) + the reference filter."""
    from .kinematics import LeverKinematics
    from .reference import ReferenceGenerator
    kin = LeverKinematics(0.05, 0.3, 0.0, 0.2, 0.05, 0.03, 0.3, 1e-6)   # unused piston part
    gen = ReferenceGenerator(feel, kin, period)
    gen.reset(0.0)
    n = int(math.floor(duration / period + 1e-9)) + 1
    t = np.arange(n) * period
    force = np.asarray(scenario.force(t), dtype=float)
    x = np.empty((n, 3))
    for k in range(n):
        x[k] = gen.step(float(force[k])).travel_f[:3]
    return t, force, x[:, 0], x[:, 1], x[:, 2]


#: Piston speed below which the quasi-static valve counts as closed, m/s.
QS_DEADBAND_MPS = 1e-6


def _branch(v: np.ndarray, deadband: float) -> np.ndarray:
    """True where the valve is on its release branch (U > 0): sign of the last
    piston speed beyond ±deadband, forward-filled; False before any motion."""
    sign = np.where(v > deadband, 1, np.where(v < -deadband, -1, 0))
    idx = np.where(sign != 0, np.arange(len(v)), -1)
    last = np.maximum.accumulate(idx)
    filled = np.where(last >= 0, sign[np.maximum(last, 0)], -1)
    return filled > 0


def quasi_static_profile(testbed: Testbed, feel: FeelProfile, scenario: Scenario, *,
                         duration: float, control_period: float = 1e-4) -> dict[str, np.ndarray]:
    """What the desired motion needs from the hydraulics, sample by sample (SI arrays).

    Along the desired pad motion (eq. 1 driven by the scenario's force, the
    reference filter), mapped to the piston by the exact kinematics: the hydraulic
    force F_h = p1·A1 − p2·A2 = m·s̈ + ½·m'·ṡ² + F_f(ṡ) − F_k (rigid bodies,
    F_f = a_f·ṡ + b_f·tanh(ṡ/2 mm/s)).  With incompressible oil the chamber flows
    are Q1 = A1·ṡ, Q2 = −A2·ṡ, and the valve (turbulent lands, eq. 7) gives in
    closed form, on the release branch (U > 0) and the apply branch (U < 0):

        release: (k·U)² = (A1³ + A2³)·ṡ² / (A1·p_S − A2·p0 − F_h),
                 p1 = p_S − (A1·ṡ/kU)²,  p2 = p0 + (A2·ṡ/kU)²;
        apply:   (k·U)² = (A1³ + A2³)·ṡ² / (F_h − A1·p0 + A2·p_S),
                 p1 = p0 + (A1·ṡ/kU)²,   p2 = p_S − (A2·ṡ/kU)².

    A non-positive denominator means the valve cannot make the force: |U| = ∞ and
    the pressures are NaN ('reachable' False).  The branch is the sign of ṡ; while
    |ṡ| < 1 µm/s the valve is closed and the chambers keep the branch of the last
    motion; before any motion they hold the simulation's rest state
    (p2 = (p_S + p0)/2, p1 from the force balance, U = 0).

    Keys: time, force (driver, N), travel (pad, m), s_k, v_k (piston, m, m/s),
    F_h (N), valve (required U, signed), p1, p2 (Pa), q1, q2 (m³/s into each
    chamber), reachable (bool).
    """
    from .kinematics import LeverKinematics
    key = json.dumps([feel_profile_to_toml_table(feel), scenario.to_table(), duration,
                      control_period], sort_keys=True)
    traj = _CACHE.get("traj" + key)
    if traj is None:
        if len(_CACHE) > 64:
            _CACHE.clear()
        traj = _CACHE["traj" + key] = _pad_trajectory(feel, scenario, duration, control_period)
    t, force, s, sd, sdd = traj
    g, cyl, fl, fr = testbed.geometry, testbed.cylinder, testbed.fluid, testbed.friction
    kin = LeverKinematics.from_testbed(testbed)
    phi, phid, phidd = s / g.r2, sd / g.r2, sdd / g.r2
    J, J1, _ = kin.jacobian_derivatives(phi)
    s_k = kin.piston_position(phi)
    v = J * phid
    a = J * phidd + J1 * phid ** 2
    m, m_s, _ = kin.effective_mass_derivatives(phi)
    F_k = force * g.r2 / J
    F_f = fr.viscous * v + fr.coulomb * np.tanh(v / 2e-3)
    F_h = m * a + 0.5 * m_s * v ** 2 + F_f - F_k
    A1, A2 = cyl.A1, cyl.A2
    pS, p0 = fl.p_supply, fl.p_tank
    k = testbed.valve.flow_coefficient
    cubes = A1 ** 3 + A2 ** 3
    release = _branch(v, QS_DEADBAND_MPS)
    den = np.where(release, A1 * pS - A2 * p0 - F_h, F_h - A1 * p0 + A2 * pS)
    reachable = den > 0.0
    safe = np.where(reachable, den, 1.0)
    u_abs = np.where(reachable, np.abs(v) * np.sqrt(cubes / safe) / k, np.inf)
    dp1, dp2 = A1 ** 2 * safe / cubes, A2 ** 2 * safe / cubes    # (A·ṡ/kU)²
    p1 = np.where(release, pS - dp1, p0 + dp1)
    p2 = np.where(release, p0 + dp2, pS - dp2)
    still = ~np.maximum.accumulate(np.abs(v) > QS_DEADBAND_MPS)   # before any motion
    p2_rest = 0.5 * (pS + p0)
    p1 = np.where(still, (p2_rest * A2 + F_h) / A1, p1)
    p2 = np.where(still, p2_rest, p2)
    u_abs = np.where(still, 0.0, u_abs)
    reachable = reachable | still
    p1 = np.where(reachable, np.maximum(p1, fl.p_vapour), np.nan)
    p2 = np.where(reachable, np.maximum(p2, fl.p_vapour), np.nan)
    return {"time": t, "force": force, "travel": s, "s_k": s_k, "v_k": v, "F_h": F_h,
            "valve": np.where(release, u_abs, -u_abs), "p1": p1, "p2": p2,
            "q1": A1 * v, "q2": -A2 * v, "reachable": reachable}


def quasi_static_metrics(testbed: Testbed, feel: FeelProfile, scenario: Scenario, *,
                         duration: float, control_period: float = 1e-4) -> dict[str, float]:
    """Sizing metrics of :func:`quasi_static_profile` under the closed-loop metric names.

    peak_valve_command is the *required* |U| (may exceed 1; ∞ where the valve
    cannot make the force), saturation_time_s the time it is >= 1; peak pressures
    are ∞ if any sample is unreachable; the tracking metrics are NaN.
    """
    q = quasi_static_profile(testbed, feel, scenario, duration=duration,
                             control_period=control_period)
    ok = bool(q["reachable"].all())
    nan = math.nan
    u = np.abs(q["valve"])
    return {
        "peak_piston_error_m": nan, "rms_piston_error_m": nan, "time_of_peak_error_s": nan,
        "peak_travel_error_m": nan, "rms_travel_error_m": nan,
        "peak_valve_command": float(u.max()),
        "saturation_time_s": float(np.count_nonzero(u >= 1.0 - 1e-9) * control_period),
        "p1_min_Pa": float(np.nanmin(q["p1"])) if ok else nan,
        "p1_max_Pa": float(np.nanmax(q["p1"])) if ok else math.inf,
        "p2_min_Pa": float(np.nanmin(q["p2"])) if ok else nan,
        "p2_max_Pa": float(np.nanmax(q["p2"])) if ok else math.inf,
        "peak_piston_force_N": float(np.max(np.abs(q["F_h"]))),
        "peak_flow_m3ps": float(max(np.abs(q["q1"]).max(), np.abs(q["q2"]).max())),
        "peak_piston_speed_mps": float(np.max(np.abs(q["v_k"]))),
        "stroke_min_m": float(q["s_k"].min()), "stroke_max_m": float(q["s_k"].max()),
        "peak_travel_m": float(q["travel"].max()), "peak_pad_force_N": float(q["force"].max()),
    }


# --------------------------------------------------------------------------------------
# Records and table
# --------------------------------------------------------------------------------------
#: Metric columns in table order (closed-loop names; quasi-static fills a subset).
METRIC_KEYS = (
    "peak_piston_error_m", "rms_piston_error_m", "time_of_peak_error_s", "peak_travel_error_m",
    "rms_travel_error_m", "peak_valve_command", "saturation_time_s", "p1_min_Pa", "p1_max_Pa",
    "p2_min_Pa", "p2_max_Pa", "peak_piston_force_N", "peak_flow_m3ps", "peak_piston_speed_mps",
    "stroke_min_m", "stroke_max_m", "peak_travel_m", "peak_pad_force_N", "max_loop_gap_m",
    "cavitation_steps", "mujoco_warnings", "feel_force_residual_rms_N",
    "feel_force_residual_peak_N")


def _write_atomic(path: Path, text: str) -> None:
    """Write, fsync, rename, fsync the folder: a reader sees the old file or the new one."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def record_path(folder: Path, case_hash: str) -> Path:
    return Path(folder) / "cases" / f"{case_hash}.json"


def read_record(folder: Path, case_hash: str) -> dict | None:
    """A finished case's record, or None (absent, unreadable or for another case)."""
    p = record_path(folder, case_hash)
    try:
        rec = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("hash") != case_hash or \
            rec.get("status") not in STATUSES:
        return None
    return rec


def write_record(folder: Path, rec: dict) -> Path:
    p = record_path(folder, rec["hash"])
    p.parent.mkdir(parents=True, exist_ok=True)
    _write_atomic(p, json.dumps(rec, indent=1, sort_keys=True))
    return p


def table_rows(definition: SweepDefinition, cases: list[Case], tasks: list[CaseTask],
               records: list[dict], folder: Path | None = None) -> tuple[list[str], list[dict]]:
    """(columns, rows) of the results table, one row per case in case-id order."""
    paths = [f.path for f in definition.fields]
    extra = sorted({k for r in records for k in r.get("metrics", {})} - set(METRIC_KEYS))
    metric_keys = list(METRIC_KEYS) + extra
    columns = (["case_id", "point_id", "scenario", *paths, "status", "reason", "objective",
                "duration_s"] + list(FIGURE_KEYS) + metric_keys + ["log"])
    rows = []
    for case, task, rec in sorted(zip(cases, tasks, records), key=lambda x: x[0].case_id):
        p_s = supply_pressure(task)
        row: dict[str, Any] = {"case_id": case.case_id, "point_id": case.point_id,
                               "scenario": case.scenario, **dict(case.values),
                               "status": rec["status"], "reason": rec["reason"],
                               "objective": definition.objective.case_value(
                                   rec["status"], rec["metrics"], rec["figures"], p_s,
                                   task.duration_s),
                               "duration_s": task.duration_s}
        for k in FIGURE_KEYS:
            row[k] = rec["figures"].get(k)
        for k in metric_keys:
            row[k] = rec["metrics"].get(k)
        log = rec.get("log")
        if log and folder is not None:
            try:
                log = str(Path(log).resolve().relative_to(Path(folder).resolve()))
            except ValueError:
                pass
        row["log"] = log or ""
        rows.append(row)
    return columns, rows


def supply_pressure(task: CaseTask) -> float:
    """p_supply of a case's testbed, Pa (the pressure term's scale)."""
    return float(task.changes.get("fluid.p_supply", task.base["fluid"]["p_supply"]))


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def rows_to_csv(columns: list[str], rows: list[dict]) -> str:
    """CSV text: floats as repr (exact), missing values empty."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in columns])
    return buf.getvalue()


def write_parquet(columns: list[str], rows: list[dict], path: Path) -> Path | None:
    """results.parquet when pyarrow is installed (else None)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    data = {}
    for c in columns:
        vals = [r.get(c) for r in rows]
        if all(v is None or isinstance(v, str) for v in vals):
            data[c] = pa.array(vals, type=pa.string())
        elif all(v is None or (isinstance(v, int) and not isinstance(v, bool)) for v in vals):
            data[c] = pa.array(vals, type=pa.int64())
        else:
            data[c] = pa.array([None if v is None else float(v) for v in vals],
                               type=pa.float64())
    pq.write_table(pa.table(data), path)
    return path


def point_rows(definition: SweepDefinition, rows: list[dict]) -> list[dict]:
    """One row per point: fields, status (worst of its cases), J (Objective.point_value),
    and each metric's worst value over the scenarios (max; min for *_min_*)."""
    paths = [f.path for f in definition.fields]
    by_point: dict[int, list[dict]] = {}
    for r in rows:
        by_point.setdefault(r["point_id"], []).append(r)
    out = []
    for pid in sorted(by_point):
        rs = by_point[pid]
        statuses = [r["status"] for r in rs]
        status = next((s for s in ("error", "diverged", "invalid") if s in statuses), "ok")
        reason = next((r["reason"] for r in rs if r["status"] == status and r["reason"]), "")
        p = {"point_id": pid, **{k: rs[0][k] for k in paths}, "status": status,
             "reason": reason,
             "objective": definition.objective.point_value(r["objective"] for r in rs)}
        for k in list(FIGURE_KEYS) + list(METRIC_KEYS):
            vals = [r[k] for r in rs if isinstance(r.get(k), float) and not math.isnan(r[k])]
            p[k] = (min(vals) if "_min" in k else max(vals)) if vals else None
        out.append(p)
    return out


def ranking(definition: SweepDefinition, points: list[dict]) -> list[dict]:
    """Points sorted by J, ties by point id; 'rank' from 1."""
    ranked = sorted(points, key=lambda p: (p["objective"], p["point_id"]))
    return [{"rank": i + 1, **p} for i, p in enumerate(ranked)]


# --------------------------------------------------------------------------------------
# Runner
# --------------------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What :func:`run_sweep` wrote and counted."""

    folder: Path
    columns: list[str]
    rows: list[dict]
    points: list[dict]
    counts: dict[str, int]           #: cases per status
    evaluated: int                   #: cases run this time (not reused)
    reused: int                      #: cases whose record already existed
    wall_s: float
    files: dict[str, Path]

    @property
    def best(self) -> dict | None:
        """The best point (lowest J) if any point succeeded."""
        ok = [p for p in self.points if p["status"] == "ok"]
        return min(ok, key=lambda p: (p["objective"], p["point_id"])) if ok else None


class _Progress:
    """tqdm bar of cases: done, failed and the rate (cases/min)."""

    def __init__(self, total: int, initial: int, failed: int, enabled: bool, desc: str):
        self.bar = None
        self.failed = failed
        self.t0 = time.perf_counter()
        self.new = 0
        if enabled:
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=initial, unit="case", desc=desc,
                            bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}"
                                       "{postfix}]")
            self._postfix()

    def _postfix(self):
        dt = time.perf_counter() - self.t0
        rate = 60.0 * self.new / dt if dt > 0 and self.new else 0.0
        self.bar.set_postfix_str(f"failed {self.failed}, {rate:.1f} cases/min", refresh=True)

    def update(self, failed: bool):
        self.new += 1
        self.failed += bool(failed)
        if self.bar is not None:
            self.bar.update(1)
            self._postfix()

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_cases(tasks: list[CaseTask], folder: Path, executor, *, progress: bool = False,
              desc: str = "cases", need_log: bool = False) -> tuple[list[dict], int, int]:
    """Records of ``tasks`` (same order): reused from ``folder/cases`` or run on ``executor``.

    Returns (records, evaluated, reused).  Invalid cases are recorded without
    being submitted.  Each finished case is written as soon as it arrives; an
    interrupted call loses only the cases still running.
    """
    from concurrent.futures import FIRST_COMPLETED, wait
    folder = Path(folder)
    (folder / "cases").mkdir(parents=True, exist_ok=True)
    for stale in (folder / "cases").glob(".*.tmp"):
        stale.unlink(missing_ok=True)
    records: list[dict | None] = [None] * len(tasks)
    hashes = [t.case_hash for t in tasks]
    first: dict[str, int] = {}
    pending = []
    reused = 0
    for i, (task, h) in enumerate(zip(tasks, hashes)):
        if h in first:                   # the same case twice (e.g. equal grid values)
            continue
        first[h] = i
        rec = read_record(folder, h)
        if rec is not None and (not need_log or rec.get("log") or rec["status"] == "invalid"):
            records[i] = rec
            reused += 1
        else:
            pending.append(i)
    failed0 = sum(1 for r in records if r is not None and r["status"] != "ok")
    bar = _Progress(len(first), len(first) - len(pending), failed0, progress, desc)
    evaluated = 0
    futures = {}
    try:
        for i in pending:
            _, _, invalid = check_case(tasks[i])
            if invalid is not None:
                write_record(folder, invalid)
                records[i] = invalid
                evaluated += 1
                bar.update(True)
            else:
                futures[executor.submit(evaluate_case, tasks[i])] = i
        waiting = set(futures)
        while waiting:
            done, waiting = wait(waiting, return_when=FIRST_COMPLETED)
            for fut in sorted(done, key=lambda f: futures[f]):
                i = futures[fut]
                try:
                    rec = fut.result()
                except BaseException as err:  # noqa: BLE001 - the executor, not the case
                    raise SweepError(
                        f"the executor failed on a case ({type(err).__name__}: {err}); "
                        f"finished cases are saved in {folder / 'cases'}: run again to "
                        "resume") from err
                if rec["hash"] != hashes[i]:
                    raise SweepError(f"record of case {i} carries another hash")
                write_record(folder, rec)
                records[i] = rec
                evaluated += 1
                bar.update(rec["status"] != "ok")
    except BaseException:
        for f in futures:
            f.cancel()
        raise
    finally:
        bar.close()
    for i, h in enumerate(hashes):
        if records[i] is None:
            records[i] = records[first[h]]
    return records, evaluated, reused


def run_sweep(definition: SweepDefinition, out: str | Path, executor=None, *,
              logs: bool = False, progress: bool = False, plots: bool = True,
              workers: int | None = None) -> SweepResult:
    """Run (or resume) a sweep into folder ``out``; see the module doc for the files.

    ``executor``: any :class:`concurrent.futures.Executor` (default: a local
    process pool of ``workers`` processes from :func:`bbw_mj.executors.make_executor`,
    shut down at the end).  ``logs``: write an MCAP log per closed-loop case into
    ``out/logs/`` (needs a file system the workers share).
    """
    from .executors import make_executor
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    import tomli_w
    _write_atomic(out / "sweep.toml", "# Sweep definition as run (self-contained; SI units)."
                  "\n# Run again: bbw-mj sweep sweep.toml --out .\n"
                  + tomli_w.dumps(_tomlable(definition.to_table())))
    cases = definition.cases()
    log_root = out / "logs"
    tasks = [definition.task(c) for c in cases]
    if logs and definition.model == "closed-loop":
        tasks = [dataclasses.replace(t, log_dir=str(log_root / f"case-{c.case_id:05d}-"
                                                               f"{t.case_hash[:8]}"))
                 for c, t in zip(cases, tasks)]
    own = executor is None
    if own:
        executor = make_executor(workers)
    try:
        records, evaluated, reused = run_cases(
            tasks, out, executor, progress=progress, desc=definition.name,
            need_log=logs and definition.model == "closed-loop")
    finally:
        if own:
            executor.shutdown(wait=True, cancel_futures=True)
    columns, rows = table_rows(definition, cases, tasks, records, out)
    files = {"definition": out / "sweep.toml"}
    files["csv"] = out / "results.csv"
    _write_atomic(files["csv"], rows_to_csv(columns, rows))
    pq = write_parquet(columns, rows, out / "results.parquet")
    if pq is not None:
        files["parquet"] = pq
    points = point_rows(definition, rows)
    ranked = ranking(definition, points)
    rank_cols = ["rank", "point_id", *[f.path for f in definition.fields], "status",
                 "objective", "reason"]
    files["ranking"] = out / "ranking.csv"
    _write_atomic(files["ranking"], rows_to_csv(rank_cols, ranked))
    counts = {s: sum(1 for r in rows if r["status"] == s) for s in STATUSES}
    wall = time.perf_counter() - t0
    if plots:
        files.update(sweep_plots(definition, points, ranked, out))
    summary = {"name": definition.name, "cases": len(rows), "points": len(points),
               "counts": counts, "evaluated": evaluated, "reused": reused,
               "wall_s": wall, "cases_per_min": 60.0 * evaluated / wall if wall > 0 else None,
               "executor": getattr(executor, "description", type(executor).__name__),
               "best": ranked[0] if ranked and ranked[0]["status"] == "ok" else None,
               "files": {k: str(v) for k, v in files.items()}}
    files["summary"] = out / "sweep.json"
    _write_atomic(files["summary"], json.dumps(summary, indent=1, default=str))
    return SweepResult(out, columns, rows, points, counts, evaluated, reused, wall, files)


def _tomlable(x):
    """Drop None values (TOML has no null)."""
    if isinstance(x, dict):
        return {k: _tomlable(v) for k, v in x.items() if v is not None}
    if isinstance(x, (list, tuple)):
        return [_tomlable(v) for v in x]
    return x


# --------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------
#: Display scaling of SI suffixes: (suffix, factor, unit).
_DISPLAY = (("_Pa", 1e-5, "bar"), ("_m", 1e3, "mm"), ("_s", 1e3, "ms"), ("_N", 1.0, "N"),
            ("_m3ps", 6e4, "L/min"), ("_mps", 1e3, "mm/s"), ("_m2", 1e6, "mm²"))


def display_scale(name: str) -> tuple[float, str]:
    """(factor, unit) to show an SI column in readable units, e.g. Pa → bar."""
    for suffix, factor, unit in _DISPLAY:
        if name.endswith(suffix):
            return factor, unit
    if name.startswith(("geometry.", "cylinder.")):
        unit = testbed_float_fields().get(name, "")
        if unit == "m":
            return 1e3, "mm"
        if unit == "rad":
            return 180.0 / math.pi, "deg"
    return 1.0, ""


def _label(name: str) -> str:
    _, unit = display_scale(name)
    return f"{name} [{unit}]" if unit else name


def _default_map_metrics(definition) -> list[str]:
    first = "peak_piston_error_m" if definition.model == "closed-loop" else "peak_valve_command"
    return ["objective", first, "p1_max_Pa", "saturation_time_s"]


def plot_maps(definition: SweepDefinition, points: list[dict], path: Path,
              fields: tuple[str, ...] | None = None,
              metrics: list[str] | None = None) -> Path | None:
    """Metric maps over one or two swept fields (the best value over the other fields).

    A full grid of the two fields is drawn as cells, any other sample as
    coloured markers; points where every case failed are black crosses.
    """
    from .plots import _plt, _save
    fields = tuple(fields or definition.map_fields or [f.path for f in definition.fields][:2])
    metrics = list(metrics or definition.map_metrics or _default_map_metrics(definition))
    if not fields:
        return None
    plt = _plt()
    ncol = min(2, len(metrics))
    nrow = math.ceil(len(metrics) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(6.0 * ncol, 4.4 * nrow), dpi=110,
                             squeeze=False)
    fa, fsa = fields[0], display_scale(fields[0])[0]
    for ax, metric in zip(axes.flat, metrics):
        fm = display_scale(metric)[0]
        best: dict[tuple, float] = {}
        failed: set[tuple] = set()
        for p in points:
            key = (p[fa], p[fields[1]]) if len(fields) == 2 else (p[fa],)
            v = p.get(metric)
            good = p["status"] == "ok" and isinstance(v, float) and math.isfinite(v)
            if good:
                best[key] = min(best.get(key, math.inf), v)
            else:
                failed.add(key)
        failed -= set(best)
        if len(fields) == 1:
            xs = sorted(best)
            ax.plot([k[0] * fsa for k in xs], [best[k] * fm for k in xs], "o-", color="tab:blue")
            for k in failed:
                ax.axvline(k[0] * fsa, color="k", lw=0.6, ls=":")
            ax.set_ylabel(_label(metric))
        else:
            fb, fsb = fields[1], display_scale(fields[1])[0]
            ua = sorted({k[0] for k in best} | {k[0] for k in failed})
            ub = sorted({k[1] for k in best} | {k[1] for k in failed})
            full = len(best) + len(failed) == len(ua) * len(ub) and len(ua) > 1 and len(ub) > 1
            if full and best:
                grid = np.full((len(ub), len(ua)), np.nan)
                for (a, b), v in best.items():
                    grid[ub.index(b), ua.index(a)] = v * fm
                ea, eb = _edges(np.array(ua) * fsa), _edges(np.array(ub) * fsb)
                im = ax.pcolormesh(ea, eb, np.ma.masked_invalid(grid), cmap="viridis",
                                   shading="flat")
            elif best:
                ks = sorted(best)
                im = ax.scatter([k[0] * fsa for k in ks], [k[1] * fsb for k in ks],
                                c=[best[k] * fm for k in ks], cmap="viridis", s=36,
                                edgecolors="k", linewidths=0.3)
            else:
                im = None
            if im is not None:
                fig.colorbar(im, ax=ax, label=_label(metric))
            if failed:
                ks = sorted(failed)
                ax.scatter([k[0] * fsa for k in ks], [k[1] * fsb for k in ks], marker="x",
                           color="k", s=40, label="invalid / failed")
                ax.legend(fontsize=7, loc="upper right")
            ax.set_ylabel(_label(fb))
        ax.set_xlabel(_label(fa))
        ax.set_title(metric, fontsize=9)
        ax.grid(alpha=0.25)
    for ax in list(axes.flat)[len(metrics):]:
        ax.axis("off")
    fig.suptitle(f"Sweep '{definition.name}': metric maps ({definition.model})", fontsize=10)
    return _save(fig, path)


def _edges(c: np.ndarray) -> np.ndarray:
    """Cell edges around sorted centres (midpoints; half a step beyond the ends)."""
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def plot_ranking(definition: SweepDefinition, ranked: list[dict], path: Path,
                 top: int = 20) -> Path:
    """Horizontal bars of the best points' J (their field values as labels)."""
    from .plots import _plt, _save
    plt = _plt()
    ok = [p for p in ranked if p["status"] == "ok"][:top]
    n_failed = sum(1 for p in ranked if p["status"] != "ok")
    fig, ax = plt.subplots(figsize=(8.5, 0.8 + 0.32 * max(len(ok), 1)), dpi=110)
    labels = []
    for p in ok:
        parts = []
        for f in definition.fields:
            s, unit = display_scale(f.path)
            parts.append(f"{f.path.split('.')[-1]}={p[f.path] * s:.4g}{unit and ' ' + unit}")
        labels.append(f"#{p['point_id']}: " + ", ".join(parts))
    y = np.arange(len(ok))
    ax.barh(y, [p["objective"] for p in ok], color="tab:blue")
    ax.set_yticks(y, labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("objective J (lower is better)")
    ax.set_title(f"Sweep '{definition.name}': best {len(ok)} of {len(ranked)} points"
                 f" ({n_failed} invalid / failed)", fontsize=9)
    ax.grid(alpha=0.25, axis="x")
    return _save(fig, path)


def sweep_plots(definition: SweepDefinition, points: list[dict], ranked: list[dict],
                out: Path) -> dict[str, Path]:
    """maps.png and ranking.png into ``out``."""
    files = {"ranking_plot": plot_ranking(definition, ranked, out / "ranking.png")}
    m = plot_maps(definition, points, out / "maps.png")
    if m is not None:
        files["maps"] = m
    return files
