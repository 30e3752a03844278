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
"""

from __future__ import annotations

import numba


def jit(fn):
    """``fn`` compiled in nopython mode, cached on disk, releasing the GIL."""
    return numba.njit(cache=True, nogil=True)(fn)
