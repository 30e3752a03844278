"""One case of a sweep (one point on one scenario): validated, then evaluated.

:func:`check_case` rejects an impossible geometry without simulating (an
``invalid`` record with the reason); :func:`evaluate_case` runs a valid case with
the closed-loop model (:meth:`bbw_mj.runs.spec.RunSpec.simulate`, optionally with
an MCAP log) or the quasi-static one and returns its record.  A case is a pure
function of its inputs: the same record, bit for bit, in any process and on any
executor; a divergence or any other failure becomes a record, never an exception.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from bbw_mj.errors import ParameterError, SimulationDiverged
from bbw_mj.feel.profile import FeelProfile, check_travel, feel_profile_from_toml_table
from bbw_mj.params.scenarios import scenario_from_table
from bbw_mj.params.testbed import Testbed, testbed_from_table
from bbw_mj.physics.kinematics import linkage_figures
from bbw_mj.runs.spec import RunSpec
from bbw_mj.studies.sweep.definition import CaseTask
from bbw_mj.studies.sweep.quasi_static import quasi_static_metrics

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


def check_case(task: CaseTask) -> tuple[Testbed | None, FeelProfile | None, dict | None]:
    """Validate a case without simulating: (testbed, feel, None) or (None, None, record)."""
    try:
        base = _cached("testbed", task.base, testbed_from_table)
        feel = _cached("feel", task.feel, feel_profile_from_toml_table)
        testbed = base.replace(**task.changes)
        check_travel(feel, testbed)
        return testbed, feel, None
    except ParameterError as err:
        return None, None, _record(task, "invalid", str(err), {}, {}, None, 0.0)


def _record(task: CaseTask, status, reason, figures, metrics, log, wall) -> dict:
    rec = {"hash": task.case_hash, "status": status, "reason": reason, "figures": figures,
           "metrics": metrics, "log": log, "wall_s": wall}
    return json.loads(json.dumps(rec))      # exactly what a reread record holds


def evaluate_case(task: CaseTask) -> dict:
    """Run one case; return its record (never raises for a failing case).

    The record: hash, status ('ok', 'invalid', 'diverged', 'error'), reason,
    figures (:func:`linkage_figures`), metrics (SI, keys of :mod:`bbw_mj.loop.metrics`),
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
            spec = RunSpec.for_setting(testbed, feel, scenario, controller=task.controller,
                                       setting=task.setting, seed=task.seed,
                                       control_period=task.control_period,
                                       physics_step=task.physics_step, duration=task.duration,
                                       controller_options=task.controller_options)
            if task.log_dir is not None:
                from bbw_mj.runs.execute import execute
                # The log names the case, not the worker's command line: a case's
                # log is the same file whichever executor ran it.
                out = execute(spec, task.log_dir, plots=False, overwrite=True,  # its own folder
                              argv=["bbw-mj", "sweep", "case", task.case_hash])
                metrics, log = out.metrics, str(out.log)
            else:
                metrics = spec.simulate(record=False).metrics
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
