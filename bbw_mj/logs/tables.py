"""Tables as files: exact CSV text of result rows, optional Parquet, the log export CSV.

Floats are written as ``repr`` (they read back bit for bit); :data:`EXPORT_COLUMNS`
is the documented column set of ``bbw-mj export`` (SI units).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np


def _cell(v) -> str:
    """One CSV cell: floats exact, None empty."""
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


#: Columns of ``bbw-mj export --csv``: (column, channel, unit).
EXPORT_COLUMNS = (
    ("time", "time", "s"), ("pedal_force", "pad_force_measured", "N"),
    ("driver_force", "driver_force", "N"), ("pedal_angle", "pedal_angle", "rad"),
    ("pedal_travel", "pedal_travel", "m"), ("pedal_travel_ref", "travel_ref", "m"),
    ("piston_position", "piston_position", "m"), ("piston_position_ref", "piston_position_ref", "m"),
    ("piston_velocity", "piston_velocity", "m/s"), ("piston_velocity_ref", "piston_velocity_ref", "m/s"),
    ("tracking_error", "tracking_error", "m"), ("p1", "p1", "Pa"), ("p2", "p2", "Pa"),
    ("valve_command", "valve_command", "1"), ("valve_opening", "valve_opening", "1"),
)


def write_export_csv(channels, path, *, source: str) -> int:
    """Write the :data:`EXPORT_COLUMNS` of a log's channels as CSV (SI, full precision).

    A comment line names the source and every column's unit; returns the row count.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = [channels[c] for _, c, _ in EXPORT_COLUMNS]
    with path.open("w") as fh:
        fh.write("# bbw-mj export of " + source + "; units: "
                 + ", ".join(f"{n} [{u}]" for n, _, u in EXPORT_COLUMNS) + "\n")
        fh.write(",".join(n for n, _, _ in EXPORT_COLUMNS) + "\n")
        np.savetxt(fh, np.column_stack(cols), delimiter=",", fmt="%.17g")
    return len(cols[0])
