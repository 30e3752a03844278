"""TOML in and out of the parameter dataclasses, with errors that name file and field.

:func:`from_toml_table` builds a dataclass (declared with :mod:`bbw_mj.params.fields`)
from a parsed TOML table and reports missing, unknown and wrongly typed fields
by their dotted path; :func:`to_toml_table` is its exact inverse, used to attach
the resolved parameters to every log.  :func:`tomlable` / :func:`untomlable`
convert free-form tables (controller options, sweep definitions) to what TOML
holds and back.  Parameter files are data only: parsed with :mod:`tomllib`,
nothing in them is imported or executed.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

from bbw_mj.errors import ParameterError
from bbw_mj.params.fields import allowed_text
from bbw_mj.params.files import MAX_TOML_BYTES, read_input_text

T = TypeVar("T")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, name: str) -> Any:
    """Check a TOML value against a field's annotated type (ints widen to float)."""
    origin = typing.get_origin(tp)
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        for a in args:
            try:
                return _coerce(value, a, name)
            except ParameterError:
                pass
        raise ParameterError(name, value, " or ".join(_type_name(a) for a in args),
                             "wrong type")
    if origin is tuple:
        (item,) = typing.get_args(tp)[:1]
        if not isinstance(value, list):
            raise ParameterError(name, value, f"an array of {_type_name(item)}",
                                 "wrong type")
        return tuple(_coerce(v, item, f"{name}[{i}]") for i, v in enumerate(value))
    if tp is tuple:              # an untyped tuple (e.g. of pairs): its class checks the items
        if not isinstance(value, list):
            raise ParameterError(name, value, "an array", "wrong type")
        return tuple(tuple(v) if isinstance(v, list) else v for v in value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(name, value, "a number", "wrong type")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(name, value, "an integer", "wrong type")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ParameterError(name, value, "true or false", "wrong type")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ParameterError(name, value, "a string", "wrong type")
        return value
    raise TypeError(f"unsupported field type {tp!r} for {name}")


def from_toml_table(cls: type[T], table: Any, *, file: str | Path | None = None,
                    prefix: str = "") -> T:
    """Build dataclass ``cls`` from a TOML table; nested dataclasses are sub-tables.

    Fields with defaults may be omitted; unknown keys are rejected (a typo must
    never silently fall back to a default).
    """
    where = prefix or "<top level>"
    if not isinstance(table, dict):
        raise ParameterError(where, table, f"a table [{where}]", "wrong type", file)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        name = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ParameterError(name, table[unknown[0]],
                             "known fields: " + ", ".join(fields),
                             "unknown field", file)
    kwargs = {}
    for name, f in fields.items():
        path = f"{prefix}.{name}" if prefix else name
        tp = hints[name]
        if name not in table:
            has_default = (f.default is not dataclasses.MISSING
                           or f.default_factory is not dataclasses.MISSING)
            if has_default:
                continue
            raise ParameterError(path, None, allowed_text(f.metadata) if f.metadata
                                 else f"a [{path}] table", "missing field", file)
        if dataclasses.is_dataclass(tp):
            kwargs[name] = from_toml_table(tp, table[name], file=file, prefix=path)
        else:
            try:
                kwargs[name] = _coerce(table[name], tp, name)
            except ParameterError as err:
                raise err.with_context(file, prefix or None) from None
    try:
        return cls(**kwargs)
    except ParameterError as err:
        raise err.with_context(file, prefix or None) from None


def parse_toml(text: str, where: str | Path) -> dict:
    """Parse TOML text (a file's or a log attachment's); malformed TOML raises ParameterError
    naming ``where``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ParameterError("<file>", str(where), "valid TOML", f"malformed TOML: {err}",
                             where) from None


def read_toml(path: str | Path) -> dict:
    """Parse a TOML file (:func:`bbw_mj.params.files.read_input_text`: a regular file of
    at most 1 MiB); a missing, unreadable or malformed file raises ParameterError."""
    return parse_toml(read_input_text(path, kind="TOML file", max_bytes=MAX_TOML_BYTES), path)


def load_toml(cls: type[T], path: str | Path) -> T:
    """Read ``path`` and build ``cls`` from it, naming the file in every error."""
    return from_toml_table(cls, read_toml(path), file=path)


def to_toml_table(obj: object) -> dict:
    """The exact inverse of :func:`from_toml_table` (every default filled in)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_toml_table(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def tomlable(value: Any) -> Any:
    """``value`` as TOML holds it: tuples become arrays, None entries of tables are dropped."""
    if isinstance(value, dict):
        return {k: tomlable(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [tomlable(v) for v in value]
    return value


def untomlable(table: dict) -> dict:
    """The inverse of :func:`tomlable` for option tables: arrays (of arrays) become tuples."""
    out = {}
    for k, v in table.items():
        if isinstance(v, list):
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        out[k] = v
    return out
