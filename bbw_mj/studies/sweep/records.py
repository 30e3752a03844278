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

import json
from pathlib import Path

from bbw_mj.logs.atomic import write_atomic
from bbw_mj.studies.sweep.definition import STATUSES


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
    write_atomic(p, json.dumps(rec, indent=1, sort_keys=True))
    return p
