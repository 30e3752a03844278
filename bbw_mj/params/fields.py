"""Field declarations of the frozen SI parameter dataclasses, and their range checks.

A parameter dataclass declares each field with :func:`quantity` (a number with a
unit, a one-line meaning and an allowed range) or :func:`option` (a bool, str or
int with its choices).  :func:`check_fields` (called from ``__post_init__``)
enforces the ranges and names the field; :func:`describe` lists every field for
the docs; :func:`safe_name` checks every name that becomes a file or folder name.
TOML reading and writing is :mod:`bbw_mj.params.toml`.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from typing import Any

from bbw_mj.errors import ParameterError


_MISSING = dataclasses.MISSING


def quantity(unit: str, doc: str, *, default: float | object = _MISSING,
             gt: float | None = None, ge: float | None = None,
             lt: float | None = None, le: float | None = None) -> Any:
    """A float field with SI unit, meaning and allowed (open/closed) bounds."""
    meta = {"unit": unit, "doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le}
    return dataclasses.field(default=default, metadata=meta)


def option(doc: str, *, default: object = _MISSING,
           choices: tuple | None = None, ge: int | None = None,
           le: int | None = None) -> Any:
    """A non-physical field (bool, int, str) with its meaning and choices."""
    meta = {"unit": "", "doc": doc, "choices": choices, "gt": None, "ge": ge,
            "lt": None, "le": le}
    return dataclasses.field(default=default, metadata=meta)


def allowed_text(meta: dict) -> str:
    """Human-readable allowed range of a field, e.g. '0 < x <= 1 m'."""
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo = hi = ""
    if meta.get("gt") is not None:
        lo = f"{meta['gt']:g} < "
    elif meta.get("ge") is not None:
        lo = f"{meta['ge']:g} <= "
    if meta.get("lt") is not None:
        hi = f" < {meta['lt']:g}"
    elif meta.get("le") is not None:
        hi = f" <= {meta['le']:g}"
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if not lo and not hi:
        return f"any finite value{unit}"
    return f"{lo}x{hi}{unit}"


def check_fields(obj: object) -> None:
    """Raise ParameterError for the first field outside its declared range."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        meta = f.metadata
        if not meta:
            continue
        if meta.get("choices") and value not in meta["choices"]:
            raise ParameterError(f.name, value, allowed_text(meta))
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        bad = (not math.isfinite(value)
               or (meta.get("gt") is not None and not value > meta["gt"])
               or (meta.get("ge") is not None and not value >= meta["ge"])
               or (meta.get("lt") is not None and not value < meta["lt"])
               or (meta.get("le") is not None and not value <= meta["le"]))
        if bad:
            raise ParameterError(f.name, value, allowed_text(meta))


def describe(cls: type) -> list[tuple[str, str, str, str]]:
    """(field path, unit, allowed range, meaning) of every field, for docs."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            rows += [(f"{f.name}.{p}", u, a, d) for p, u, a, d in describe(hints[f.name])]
        else:
            rows.append((f.name, f.metadata.get("unit", ""),
                         allowed_text(f.metadata), f.metadata.get("doc", "")))
    return rows


#: A name usable as one path component on every OS: letters, digits, ``_ - . +``, not
#: starting with a dot, at most 100 characters.
SAFE_NAME = re.compile(r"[A-Za-z0-9_+-][A-Za-z0-9_.+-]{0,99}")


def safe_name(value: object, field: str, file: str | None = None) -> str:
    """``value`` if it can be one path component inside an output folder, else ParameterError.

    Used wherever a name from a definition file or a log becomes part of a file
    or folder name, so no name can reach outside the output root (no ``/``,
    ``\\``, ``..``, hidden files, empty names or control characters).
    """
    if not isinstance(value, str) or not SAFE_NAME.fullmatch(value):
        raise ParameterError(field, value, "1 to 100 of A-Z a-z 0-9 _ - . +, not starting "
                             "with '.'", "not usable as a file name", file)
    return value


def slug(text: str) -> str:
    """``text`` with every character :data:`SAFE_NAME` does not allow replaced by ``_``.

    The file-name form of a free-text name (e.g. a scenario read from "my trace.csv");
    the result still goes through :func:`safe_name` where it becomes a path.
    """
    out = re.sub(r"[^A-Za-z0-9_.+-]", "_", text)[:100]
    return "_" + out[1:] if out.startswith(".") else out
