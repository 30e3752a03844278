"""Measured records for plant identification: CSV (the columns of ``bbw-mj export``) or MCAP.

A record is a uniformly sampled measured run: the inputs ``valve_command`` (1) and
``pedal_force`` (N, the strain gauge on the pad; 0 N when absent) and any of the
responses ``pedal_angle`` (rad), ``pedal_travel`` (m), ``piston_position`` (m), ``p1``
and ``p2`` (Pa, absolute).  A CSV has optional ``#`` comment lines, then a header naming
``time`` (s), ``valve_command`` and at least one response; the other columns of
:data:`bbw_mj.logs.tables.EXPORT_COLUMNS` are read past, any other column is refused.
An MCAP log of this tool gives its measured channels (``pad_force_measured``,
``pedal_angle_measured``, ``p1_measured``, ``p2_measured``) and the commanded valve.
Every record is identified by the SHA-256 of its file.
"""

from __future__ import annotations

import csv
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bbw_mj.errors import ParameterError
from bbw_mj.logs.tables import EXPORT_COLUMNS
from bbw_mj.params.files import MAX_CSV_BYTES, read_input_text

#: The responses a record may hold (column → unit); the simulated channel has the same name.
RESPONSES = {"pedal_angle": "rad", "pedal_travel": "m", "piston_position": "m",
             "p1": "Pa", "p2": "Pa"}
#: Inputs: the replayed valve command and the pad force (column → unit).
INPUTS = {"valve_command": "1", "pedal_force": "N"}
#: Every column a record CSV may name: time, the inputs, the responses, and the rest of
#: the export columns (read past).
KNOWN_COLUMNS = ("time", *INPUTS, *RESPONSES, *(c for c, _, _ in EXPORT_COLUMNS))
#: Fewest samples of a record.
MIN_SAMPLES = 100
#: Largest relative deviation of a sample interval from the mean one.
UNIFORM_TOLERANCE = 1e-6
#: Channels of a log taken as the record (record column → log channel).
LOG_CHANNELS = {"time": "time", "valve_command": "valve_command",
                "pedal_force": "pad_force_measured", "pedal_angle": "pedal_angle_measured",
                "p1": "p1_measured", "p2": "p2_measured"}


@dataclass(frozen=True, eq=False)
class Record:
    """A measured run (SI): time from 0 s, valve command, pad force, responses by name."""

    name: str
    time: np.ndarray
    valve_command: np.ndarray
    pedal_force: np.ndarray
    responses: dict
    source: str = ""
    sha256: str = ""
    #: N, the driver's force the replay pushes the pad with (None: from the gauge force,
    #: :func:`bbw_mj.studies.identify.replay.driver_force`)
    drive_force: np.ndarray | None = None

    @property
    def dt(self) -> float:
        """Sample interval, s."""
        return float((self.time[-1] - self.time[0]) / (self.time.size - 1))

    @property
    def duration(self) -> float:
        """Last sample time, s (the first is 0)."""
        return float(self.time[-1])


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def make_record(name: str, columns: dict, where: str = "", sha256: str = "") -> Record:
    """A checked :class:`Record` from arrays by column name (time shifted to start at 0)."""
    if "time" not in columns or "valve_command" not in columns:
        missing = "time" if "time" not in columns else "valve_command"
        raise ParameterError(missing, None, "columns time, valve_command and at least one of "
                             + ", ".join(RESPONSES), "missing column", where or None)
    responses = {k: np.asarray(columns[k], float) for k in RESPONSES if k in columns}
    if not responses:
        raise ParameterError("<columns>", sorted(columns), "at least one response of "
                             + ", ".join(RESPONSES), "nothing to fit to", where or None)
    t = np.asarray(columns["time"], float)
    if t.size < MIN_SAMPLES:
        raise ParameterError("time", f"{t.size} samples", f">= {MIN_SAMPLES} samples",
                             "record too short", where or None)
    arrays = {"valve_command": columns["valve_command"],
              "pedal_force": columns.get("pedal_force", np.zeros(t.size)), **responses}
    for key, arr in (("time", t), *arrays.items()):
        arr = np.asarray(arr, float)
        if arr.shape != t.shape or not np.all(np.isfinite(arr)):
            raise ParameterError(key, "non-finite or missing values", "a finite number in "
                                 "every row", None, where or None)
    gaps = np.diff(t)
    mean = (t[-1] - t[0]) / (t.size - 1)
    if not mean > 0 or np.max(np.abs(gaps - mean)) > UNIFORM_TOLERANCE * mean + 1e-12:
        raise ParameterError("time", f"intervals {gaps.min():.6g} … {gaps.max():.6g} s",
                             "uniform sampling (one interval, within 1e-6 relative)",
                             "not uniformly sampled", where or None)
    u = np.asarray(arrays["valve_command"], float)
    if np.max(np.abs(u)) > 1.0 + 1e-12:
        raise ParameterError("valve_command", float(np.max(np.abs(u))), "-1 <= U <= 1",
                             None, where or None)
    return Record(name, t - t[0], u, np.asarray(arrays["pedal_force"], float),
                  {k: arrays[k] for k in responses}, where, sha256)


def read_record_csv(path: str | Path) -> Record:
    """A record from a CSV file (module doc); errors name the file, line and column."""
    path = Path(path)
    text = read_input_text(path, kind="CSV file", max_bytes=MAX_CSV_BYTES)
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    rows = list(csv.reader(lines))
    if not rows:
        raise ParameterError("header", "<empty>", "a header naming time, valve_command and "
                             "responses", "empty CSV", path)
    header = [c.strip() for c in rows[0]]
    for c in header:
        if c not in KNOWN_COLUMNS:
            raise ParameterError(f"column {c!r}", c, ", ".join(dict.fromkeys(KNOWN_COLUMNS)),
                                 "unknown column", path)
    if len(set(header)) != len(header):
        raise ParameterError("header", header, "each column once", "repeated column", path)
    for i, r in enumerate(rows[1:], start=2):
        if len(r) != len(header):
            raise ParameterError(f"data row {i - 1}", r, f"{len(header)} values",
                                 "wrong number of columns", path)
    try:
        data = np.array([[float(x) for x in r] for r in rows[1:]], dtype=float)
    except ValueError:
        for i, r in enumerate(rows[1:], start=1):
            for c, x in zip(header, r):
                try:
                    float(x)
                except ValueError:
                    raise ParameterError(f"data row {i}, column {c}", x, "a number (SI units)",
                                         "not a number", path) from None
        raise
    data = data.reshape(-1, len(header))
    columns = {c: data[:, i] for i, c in enumerate(header)}
    return make_record(path.stem, columns, str(path), file_sha256(path))


def read_record_log(path: str | Path) -> Record:
    """A record from an MCAP log of this tool: its measured channels (module doc)."""
    from bbw_mj.logs.mcap import read_log
    path = Path(path)
    ch = read_log(path).channels()
    columns = {col: ch[name] for col, name in LOG_CHANNELS.items() if name in ch}
    return make_record(path.stem, columns, str(path), file_sha256(path))


def read_record(path: str | Path) -> Record:
    """A record from a ``.csv`` or an ``.mcap`` file."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return read_record_csv(path)
    if suffix == ".mcap":
        return read_record_log(path)
    raise ParameterError("RECORD", str(path), "a .csv record or an .mcap log", "unknown file type")


def write_record_csv(record_columns: dict, path: str | Path, comment: str = "") -> Path:
    """Write arrays by column name (time first) as a record CSV (full precision)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = ["time", *(c for c in record_columns if c != "time")]
    units = {"time": "s", **INPUTS, **RESPONSES}
    with path.open("w") as fh:
        if comment:
            fh.write("".join(f"# {ln}\n" for ln in comment.splitlines()))
        fh.write("# units: " + ", ".join(f"{n} [{units.get(n, '')}]" for n in names) + "\n")
        fh.write(",".join(names) + "\n")
        np.savetxt(fh, np.column_stack([record_columns[n] for n in names]), delimiter=",",
                   fmt="%.17g")
    return path


def sample_interval_check(dt: float, where: str) -> float:
    """``dt`` if it is a usable control period (1 µs … 0.1 s), else ParameterError."""
    if not (math.isfinite(dt) and 1e-6 <= dt <= 0.1):
        raise ParameterError("time", f"interval {dt:.6g} s", "1e-6 <= interval <= 0.1 s",
                             None, where)
    return dt
