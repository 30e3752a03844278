"""The one way per-sample code is compiled: numba ``njit`` with an on-disk cache.

Blocks of the control sample (filters, the eq. (1) solver, the reference
generator, sensors, scenario forces, controllers, metrics) are written once as
plain functions of float64 arrays and scalars in the subset numba compiles, and
decorated with :func:`jit`.  The Python classes of the loop call the compiled
function; a compiled driver calls the same one, so both paths run the same
machine code.  Conventions:

* ``params`` — a float64 array the block only reads (its constants, SI), built
  once by the Python class from its configuration; ``state`` — a float64 array
  the block updates in place (owned by the run, never by a module);
* slot indices are module-level ``int`` constants (numba freezes them);
* scalar inputs and outputs are floats; several outputs are returned as a tuple;
* no Python objects, no exceptions on the hot path (invalid input is rejected
  when the params are built).

``cache=True`` keeps the machine code in ``__pycache__`` so a second process
(a sweep worker, the next run) loads it instead of compiling; addresses are
always passed in as integers, never compiled in, so the cache stays valid.
numba alone would check only the stamp of a function's own file, so a compiled
caller would keep a stale copy of a callee edited in another file: the
package's cache entries are stamped with a hash of all its sources instead
(any edit of bbw_mj/ or controllers/ recompiles what is used next).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numba
import numba.extending
try:                                   # numba >= 0.6x names these publicly
    from numba.core.caching import CacheImpl, InTreeCacheLocator
except ImportError:                    # pragma: no cover - older numba
    from numba.core.caching import _CacheImpl as CacheImpl
    from numba.core.caching import _InTreeCacheLocator as InTreeCacheLocator

#: The source trees whose compiled functions share one cache stamp.
SOURCE_ROOTS = (Path(__file__).resolve().parent, Path(__file__).resolve().parents[1] / "controllers")


def sources_stamp() -> str:
    """SHA-256 over the path and bytes of every .py file of :data:`SOURCE_ROOTS` and the
    MuJoCo version (compiled code holds offsets of its structs)."""
    from importlib.metadata import PackageNotFoundError, version
    h = hashlib.sha256()
    try:
        h.update(("mujoco " + version("mujoco")).encode())
    except PackageNotFoundError:  # pragma: no cover - mujoco is a dependency
        pass
    for root in SOURCE_ROOTS:
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root.parent)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


class _PackageCacheLocator(InTreeCacheLocator):
    """numba's in-tree cache, invalidated by a change of any of the package's sources."""

    _stamp: str | None = None

    @classmethod
    def from_function(cls, py_func, py_file):
        path = Path(py_file).resolve()
        if not any(root in path.parents for root in SOURCE_ROOTS):
            return None
        return super().from_function(py_func, py_file)

    def get_source_stamp(self):
        if _PackageCacheLocator._stamp is None:
            _PackageCacheLocator._stamp = sources_stamp()
        return _PackageCacheLocator._stamp


if _PackageCacheLocator not in CacheImpl._locator_classes:
    CacheImpl._locator_classes.insert(0, _PackageCacheLocator)


def jit(fn):
    """``fn`` compiled in nopython mode, cached on disk, releasing the GIL."""
    return numba.njit(cache=True, nogil=True)(fn)


def jitable(fn):
    """``fn`` unchanged for Python, and compiled inline where compiled code calls it
    (numba's ``register_jitable``): for the pure equations shared by both paths."""
    return numba.extending.register_jitable(fn)
