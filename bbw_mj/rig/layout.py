"""Field offsets of MuJoCo's ``mjModel`` and ``mjData`` from the headers the wheel ships.

Compiled code reads a few fields the bindings expose only as attributes (the
disable flags ``mjModel.opt.disableflags``, the warning counters
``mjData.warning[i].number``, the constraint count ``mjData.nefc`` and the
pointers ``mjData.efc_*``, which move as MuJoCo refills its arena each step).
Their offsets come from the published struct declarations,
``<mujoco package>/include/mujoco/mjmodel.h`` and ``mjdata.h``: a small, strict
parser reads each ``typedef struct … { … } name;`` into a ``ctypes.Structure``
(so the platform's C layout rules place every field) and refuses any
declaration it does not understand (:class:`LayoutError`) rather than guess.
tests/test_native.py checks the offsets against the bindings' own values.
"""

from __future__ import annotations

import ctypes
import functools
import re
from pathlib import Path

import mujoco
from bbw_mj.errors import BbwError


class LayoutError(BbwError, OSError):
    """The installed MuJoCo headers declare a struct this parser does not understand."""


#: Scalar types of the headers, as ctypes types.  mjtNum is double in the bindings
#: (checked against ``mujoco.MjData(...).qpos.dtype`` in :func:`_layout`).
_SCALARS = {
    "mjtNum": ctypes.c_double, "double": ctypes.c_double, "float": ctypes.c_float,
    "int": ctypes.c_int, "unsigned int": ctypes.c_uint, "char": ctypes.c_char,
    "unsigned char": ctypes.c_ubyte, "mjtByte": ctypes.c_ubyte, "mjtBool": ctypes.c_bool,
    "mjtSize": ctypes.c_int64, "int64_t": ctypes.c_int64, "uint64_t": ctypes.c_uint64,
    "size_t": ctypes.c_size_t, "uintptr_t": ctypes.c_size_t,
}

_FIELD = re.compile(r"^(?P<type>(?:const\s+)?(?:unsigned\s+)?[A-Za-z_]\w*)\s*(?P<ptr>\**)\s*"
                    r"(?P<name>[A-Za-z_]\w*)\s*(?P<dims>(?:\[[^\]]+\])*)$")


def include_dir() -> Path:
    """The folder of the installed MuJoCo's public headers."""
    path = Path(mujoco.__file__).resolve().parent / "include" / "mujoco"
    if not (path / "mjdata.h").is_file():
        raise LayoutError(f"the MuJoCo package at {path.parent.parent} ships no headers "
                          "(include/mujoco/mjdata.h): its struct layout is unknown")
    return path


def _strip_comments(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def _constants(texts: list[str]) -> dict[str, int]:
    """Integer ``#define``s and the members of every ``enum`` in ``texts``."""
    values: dict[str, int] = {}
    for text in texts:
        for name, value in re.findall(r"^\s*#define\s+(mj\w+)\s+(\d+)\s*$", text, flags=re.M):
            values[name] = int(value)
        for body in re.findall(r"\benum\s+\w*\s*\{(.*?)\}", text, flags=re.S):
            nxt = 0
            for item in (i.strip() for i in body.split(",")):
                if not item:
                    continue
                name, _, expr = (s.strip() for s in item.partition("="))
                if expr:
                    try:
                        nxt = _evaluate(expr, values, name)
                    except LayoutError:     # not a size: unknown unless a struct needs it
                        nxt = None
                if nxt is not None:
                    values[name] = nxt
                    nxt += 1
    return values


def _evaluate(expr: str, values: dict[str, int], where: str) -> int:
    """An integer expression of literals, known names, ``*``, ``+``, ``-``, ``<<``, ``|``."""
    tokens = re.findall(r"\d+|[A-Za-z_]\w*|<<|[*+\-|()]|\S", expr)
    out = []
    for tok in tokens:
        if tok.isdigit() or tok in ("*", "+", "-", "<<", "|", "(", ")"):
            out.append(tok)
        elif tok in values:
            out.append(str(values[tok]))
        else:
            raise LayoutError(f"cannot evaluate '{expr}' in the MuJoCo headers ({where}): "
                              f"unknown '{tok}'")
    return int(eval(" ".join(out), {"__builtins__": {}}))   # only digits and operators


def _split_struct(body: str, where: str) -> list[str]:
    """The declarations of a struct body, nested ``struct { … } name;`` kept whole."""
    items, depth, start = [], 0, 0
    for i, ch in enumerate(body):
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        elif ch == ";" and depth == 0:
            items.append(body[start:i].strip())
            start = i + 1
    if body[start:].strip() or depth:
        raise LayoutError(f"unbalanced declaration in MuJoCo's {where}")
    return [s for s in items if s]


def _struct_type(name: str, body: str, structs: dict, values: dict) -> type:
    fields = []
    for decl in _split_struct(body, name):
        if "#" in decl:
            raise LayoutError(f"a preprocessor directive inside MuJoCo's {name}: {decl!r}")
        nested = re.fullmatch(r"struct\s*\{(?P<body>.*)\}\s*(?P<name>\w+)", decl, flags=re.S)
        if nested:
            ctype = _struct_type(f"{name}.{nested['name']}", nested["body"], structs, values)
            fields.append((nested["name"], ctype))
            continue
        m = _FIELD.match(" ".join(decl.split()))
        if m is None:
            raise LayoutError(f"cannot read the declaration {decl!r} of MuJoCo's {name}")
        base = re.sub(r"^const\s+", "", m["type"])
        if m["ptr"]:
            ctype = ctypes.c_void_p
        elif base in _SCALARS:
            ctype = _SCALARS[base]
        elif base in structs:
            ctype = structs[base]
        else:
            raise LayoutError(f"unknown type '{base}' of {name}.{m['name']} in the MuJoCo headers")
        for dim in reversed(re.findall(r"\[([^\]]+)\]", m["dims"])):
            ctype = ctype * _evaluate(dim, values, f"{name}.{m['name']}")
        fields.append((m["name"], ctype))
    return type(name, (ctypes.Structure,), {"_fields_": fields})


@functools.lru_cache(maxsize=None)
def _layout() -> dict[str, type]:
    """ctypes structures of every ``typedef struct`` of mjmodel.h and mjdata.h."""
    inc = include_dir()
    texts = {n: _strip_comments((inc / n).read_text()) for n in ("mjtype.h", "mjmodel.h",
                                                                 "mjdata.h")}
    values = _constants(list(texts.values()))
    structs: dict[str, type] = {}
    for header in ("mjmodel.h", "mjdata.h"):
        for m in re.finditer(r"typedef\s+struct\s+\w+\s*\{", texts[header]):
            depth, i = 1, m.end()
            while depth:
                if i >= len(texts[header]):
                    raise LayoutError(f"unterminated struct in MuJoCo's {header}")
                depth += {"{": 1, "}": -1}.get(texts[header][i], 0)
                i += 1
            tail = re.match(r"\s*(\w+)\s*;", texts[header][i:])
            if tail is None:
                raise LayoutError(f"cannot read a typedef's name in MuJoCo's {header}")
            structs[tail[1]] = _struct_type(tail[1], texts[header][m.end():i - 1], structs, values)
    for name in ("mjModel", "mjData", "mjOption", "mjWarningStat"):
        if name not in structs:
            raise LayoutError(f"the MuJoCo headers declare no struct {name}")
    return structs


def offset(struct: str, path: str) -> int:
    """Byte offset of ``path`` (e.g. ``"opt.disableflags"``, ``"warning[3].number"``,
    ``"nefc"``) inside MuJoCo's ``struct`` ("mjModel", "mjData")."""
    ctype, total = _layout()[struct], 0
    for part in path.split("."):
        m = re.fullmatch(r"(\w+)((?:\[\d+\])*)", part)
        field = dict(ctype._fields_).get(m[1]) if m else None
        if field is None:
            raise LayoutError(f"MuJoCo's {ctype.__name__} has no field '{part}' ({path})")
        total += getattr(ctype, m[1]).offset
        ctype = field
        for index in map(int, re.findall(r"\[(\d+)\]", m[2])):
            if not issubclass(ctype, ctypes.Array) or not 0 <= index < ctype._length_:
                raise LayoutError(f"index {index} out of range in {struct}.{path}")
            ctype = ctype._type_
            total += index * ctypes.sizeof(ctype)
    return total


def field_type(struct: str, path: str) -> type:
    """The ctypes type of ``path`` in ``struct`` (as :func:`offset` walks it)."""
    ctype = _layout()[struct]
    for part in path.split("."):
        m = re.fullmatch(r"(\w+)((?:\[\d+\])*)", part)
        ctype = dict(ctype._fields_)[m[1]]
        for _ in re.findall(r"\[(\d+)\]", m[2]):
            ctype = ctype._type_
    return ctype
