"""The record store of a sweep: one atomically written ``cases/<hash>.json`` per case.

A record is keyed by the SHA-256 of the case's complete inputs; a sweep started
again skips every case whose record exists.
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
