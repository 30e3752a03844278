"""MuJoCo's C functions from compiled code: addresses in, calls out, nothing compiled in.

A compiled driver calls ``mj_step1``/``mj_step2`` (or ``mj_step``, ``mj_forward``)
of the same ``libmujoco`` the Python bindings use, on the ``mjModel*``/``mjData*``
of :func:`handles`, given as integers: the machine code holds no address, so
numba caches it on disk (:mod:`bbw_mj.jit`) and one compiled function serves
every model, data and thread.  Calling ``mj_step`` this way gives the same state
as ``mujoco.mj_step`` bit for bit, at the same cost per step
(tests/test_native.py; docs/performance.md).  The few struct fields compiled code
reads beside the public arrays are found through :func:`field_address`, from the
published layout (:mod:`bbw_mj.rig.layout`).
"""

from __future__ import annotations

import ctypes
import glob
import os

import mujoco
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from bbw_mj.jit import jit

_LIBRARY = None


def _library() -> ctypes.CDLL:
    global _LIBRARY
    if _LIBRARY is None:
        found = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*"))
                       + glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco*.dylib"))
                       + glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "mujoco*.dll")))
        if not found:
            raise OSError(f"no MuJoCo library beside {mujoco.__file__}")
        _LIBRARY = ctypes.CDLL(found[0])
    return _LIBRARY


def handles(model: mujoco.MjModel, data: mujoco.MjData | None = None) -> tuple[int, int]:
    """The ``mjModel*`` and ``mjData*`` (0 without ``data``) of the bindings' objects, as
    integers, for calling MuJoCo's C API from compiled code.

    The one use of the bindings' ``_address`` attribute in bbw_mj: it is how MuJoCo's
    maintainers point users to the raw pointer of an MjModel/MjData/MjSpec for
    exactly this (google-deepmind/mujoco issues #2453, #2564)."""
    return int(model._address), (0 if data is None else int(data._address))


def function_address(name: str) -> int:
    """The address of MuJoCo's C function ``name`` (e.g. 'mj_step'), as an integer."""
    return ctypes.cast(getattr(_library(), name), ctypes.c_void_p).value


@intrinsic
def as_pointer(typingctx, address):
    """uint64 address → void* (numba has no built-in cast)."""
    sig = types.voidptr(types.uint64)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)
    return sig, codegen


@intrinsic
def call_model_data(typingctx, function, model, data):
    """Call the C function ``void f(const mjModel*, mjData*)`` at ``function`` (uint64s)."""
    sig = types.void(types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.VoidType(), [cgutils.voidptr_t, cgutils.voidptr_t])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], cgutils.voidptr_t),
                         builder.inttoptr(args[2], cgutils.voidptr_t)])
        return context.get_dummy_value()
    return sig, codegen


@jit
def step_n(mj_step, model, data, n):
    """``n`` calls of the C function at ``mj_step`` on (model, data) addresses (uint64)."""
    for _ in range(n):
        call_model_data(mj_step, model, data)


def field_address(struct: str, base: int, path: str, value=None, ctype=None) -> int:
    """The address of field ``path`` of the ``struct`` ("mjModel", "mjData") at ``base``
    (from :func:`handles`), at its offset in the published layout
    (:func:`bbw_mj.rig.layout.offset`).  With ``value`` the field is first checked to
    hold it (read as ``ctype``, default the declared type; a pointer field as an
    address): a header that does not describe the running library is refused."""
    from bbw_mj.rig import layout
    address = base + layout.offset(struct, path)
    if value is not None:
        kind = ctype or layout.field_type(struct, path)
        held = kind.from_address(address).value
        if held != value:
            raise layout.LayoutError(
                f"{struct}.{path} at its published offset holds {held!r}, the bindings "
                f"say {value!r}: the headers do not describe this MuJoCo library")
    return address


#: Slots of :func:`efc_addresses`: where mjData keeps its constraint rows.
EFC_N, EFC_TYPE, EFC_ID, EFC_FORCE = range(4)


def efc_addresses(model, data) -> np.ndarray:
    """Addresses (uint64) of ``nefc`` (int32) and of the pointers to ``efc_type``,
    ``efc_id``, ``efc_force`` inside ``data``'s mjData (those arrays move as the arena is
    refilled each step): compiled code reads the constraint rows through them."""
    _, base = handles(model, data)
    out = np.empty(4, dtype=np.uint64)
    out[EFC_N] = field_address("mjData", base, "nefc", int(data.nefc))
    for slot, name in ((EFC_TYPE, "efc_type"), (EFC_ID, "efc_id"), (EFC_FORCE, "efc_force")):
        array = getattr(data, name)
        out[slot] = field_address("mjData", base, name,
                                  array.ctypes.data if array.size else None)
    return out


def warning_addresses(model, data, warnings) -> np.ndarray:
    """Addresses (uint64) of the counters ``data.warning[i].number`` (int32) of
    ``warnings`` (mjtWarning values)."""
    _, base = handles(model, data)
    return np.array([field_address("mjData", base, f"warning[{int(w)}].number",
                                   int(data.warning[int(w)].number)) for w in warnings],
                    dtype=np.uint64)


def disableflags_address(model) -> int:
    """Address of ``model.opt.disableflags`` (int32) inside the mjModel struct."""
    base, _ = handles(model)
    return field_address("mjModel", base, "opt.disableflags", int(model.opt.disableflags))


def check_layout(model, data) -> None:
    """Refuse headers that do not describe this library: the pointers to qpos, act, ctrl
    and the timestep at their published offsets must be the bindings' own."""
    m, d = handles(model, data)
    for name in ("qpos", "qvel", "act", "ctrl", "qacc"):
        array = getattr(data, name)
        if array.size:
            field_address("mjData", d, name, array.ctypes.data)
    field_address("mjModel", m, "opt.timestep", float(model.opt.timestep))
    field_address("mjModel", m, "nq", int(model.nq))
