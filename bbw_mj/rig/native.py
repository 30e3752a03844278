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
