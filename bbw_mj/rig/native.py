"""MuJoCo's C functions from compiled code: addresses in, calls out, nothing compiled in.

A compiled driver calls ``mj_step`` (or ``mj_step1``/``mj_step2``) of the same
``libmujoco`` the Python bindings use, on the ``MjModel``/``MjData`` addresses it is
given as integers: the machine code holds no address, so numba caches it on disk
(:mod:`bbw_mj.jit`) and one compiled function serves every model, data and thread.
Calling ``mj_step`` this way gives the same state as ``mujoco.mj_step`` bit for bit,
at the same cost per step (tests/test_native.py; docs/performance.md).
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
def address_of(typingctx, pointer):
    """void* → its address as uint64 (the inverse of :func:`as_pointer`)."""
    sig = types.uint64(types.voidptr)

    def codegen(context, builder, signature, args):
        return builder.ptrtoint(args[0], ir.IntType(64))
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


def field_address(struct_address: int, size_bytes: int, get, set_, dtype) -> int:
    """The address of a scalar field inside a MuJoCo struct, found by writing it.

    MuJoCo's structs embed some scalars (``mjModel.opt.disableflags``,
    ``mjData.warning[i].number``) that the bindings expose only as attributes.
    Two distinct values are written through ``set_`` and the one offset within
    the first ``size_bytes`` whose content follows both is the field; the
    original value is restored.  Raises OSError if no single offset matches.
    """
    width = np.dtype(dtype).itemsize
    view = np.ctypeslib.as_array((ctypes.c_char * (size_bytes - size_bytes % width))
                                 .from_address(struct_address)).view(dtype)
    original = get()
    found = None
    try:
        candidates = None
        for probe in (0x5A3C1F, 0x2B6D47):
            set_(probe)
            hits = set(np.flatnonzero(view == probe).tolist())
            candidates = hits if candidates is None else candidates & hits
        if len(candidates) == 1:
            found = candidates.pop() * width
    finally:
        set_(original)
    if found is None:
        raise OSError("cannot locate the field in the MuJoCo struct")
    return struct_address + found


def disableflags_address(model) -> int:
    """Address of ``model.opt.disableflags`` (int32) inside the mjModel struct."""
    opt = model.opt

    def set_(v):
        opt.disableflags = v
    return field_address(model._address, 4096, lambda: opt.disableflags, set_, "int32")


def pointer_field_offset(struct_address: int, pointer: int, limit: int = 1 << 22) -> int:
    """Offset of the first field of a struct that holds ``pointer``, read 4 KiB at a time
    (so nothing past that field, which lies inside the struct, is read)."""
    step = 4096
    for start in range(0, limit, step):
        chunk = (ctypes.c_uint64 * (step // 8)).from_address(struct_address + start)
        for i, value in enumerate(chunk):
            if value == pointer:
                return start + 8 * i
    raise OSError("pointer not found in the MuJoCo struct")


def common_pointer_offset(structs, pointers) -> int:
    """The one offset at which each struct (address) holds its pointer: the first
    candidate of the first struct that the others confirm (in one model an empty
    array may start where the next one does, so a single struct can mislead)."""
    first = pointer_field_offset(structs[0], pointers[0])
    span = first + (1 << 16)
    words = (ctypes.c_uint64 * (span // 8)).from_address(structs[0])
    for offset in range(first, span, 8):
        if words[offset // 8] == pointers[0] and all(
                ctypes.c_uint64.from_address(a + offset).value == q
                for a, q in zip(structs[1:], pointers[1:])):
            return offset
    raise OSError("cannot locate a pointer field of a MuJoCo struct")


def warning_number_address(data, warning: int) -> int:
    """Address of ``data.warning[warning].number`` (int32) inside the mjData struct.

    The warnings lie before mjData's array pointers (after the solver statistics),
    so the search stops at the pointer to ``qpos``."""
    w = data.warning[warning]

    def set_(v):
        w.number = v
    span = pointer_field_offset(data._address, data.qpos.ctypes.data)
    return field_address(data._address, span, lambda: w.number, set_, "int32")


#: Slots of :func:`efc_offsets`: where mjData keeps the constraint rows.
EFC_N, EFC_TYPE, EFC_ID, EFC_FORCE = range(4)


def efc_offsets(data) -> np.ndarray:
    """Offsets in the mjData struct of ``nefc`` (int32) and of the pointers to
    ``efc_type``, ``efc_id``, ``efc_force`` (which move as the arena is refilled each
    step): compiled code reads the constraint rows through them.  ``data`` must hold
    at least one constraint row (the rig's loop closure always does)."""
    if data.nefc < 1:
        raise OSError("no constraint rows to locate the efc arrays by")
    span = pointer_field_offset(data._address, data.qpos.ctypes.data)
    ints = np.ctypeslib.as_array((ctypes.c_int32 * (span // 4)).from_address(data._address))
    pattern = np.array([data.ne, data.nf, data.nl, data.nefc], dtype=np.int32)
    windows = np.lib.stride_tricks.sliding_window_view(ints, 4)
    hits = np.flatnonzero((windows == pattern).all(axis=1))
    if len(hits) != 1:
        raise OSError("cannot locate mjData.nefc")
    out = np.empty(4, dtype=np.int64)
    out[EFC_N] = 4 * (int(hits[0]) + 3)
    out[EFC_TYPE] = pointer_field_offset(data._address, data.efc_type.ctypes.data)
    out[EFC_ID] = pointer_field_offset(data._address, data.efc_id.ctypes.data)
    out[EFC_FORCE] = pointer_field_offset(data._address, data.efc_force.ctypes.data)
    return out
