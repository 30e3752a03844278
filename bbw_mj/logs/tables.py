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
import io
from pathlib import Path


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
