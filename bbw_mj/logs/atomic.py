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

import os
from pathlib import Path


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
