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

``cache=True`` keeps the machine code on disk so a second process (a sweep
worker, the next run) loads it instead of compiling; addresses are always passed
in as integers, never compiled in, so the cache stays valid.

The cache, through numba's public settings only.  numba stamps a cached function
with its own file alone, so a compiled caller would keep a stale copy of a callee
(or of a constant) from another file.  The package's compiled functions are
therefore cached in one folder per version of the compiled sources,
:func:`cache_dir`: ``ROOT/bbw_mj-STAMP`` where STAMP (:func:`sources_stamp`) hashes
the files of :data:`COMPILED_MODULES` (every module whose code is compiled into
the loop, and those whose constants it freezes), MuJoCo's, numba's and Python's
versions.  An edit of any of them starts a new folder (a cold compile); an edit
anywhere else (the command line, the plots, the docs) keeps the cache.  ROOT is
``NUMBA_CACHE_DIR`` when set (numba's own first choice), else the package's
``__pycache__`` when it can be written, else numba's user-wide cache folder
(``~/.cache/numba``, or ``$XDG_CACHE_HOME/numba``), so a read-only install still
compiles once per user; the four most recently used stamp folders of a ROOT are
kept.  A controller law of the user's (:func:`controller_jit`) is cached the same
way beside its own file, one folder per module name.

The one use of numba beyond its documented decorator options is in
:func:`_cache_folder_for`: it assigns ``numba.config.CACHE_DIR`` (the
programmatic form of ``NUMBA_CACHE_DIR``) while a function is decorated, and
relies on numba fixing a function's cache folder when it is decorated with
``cache=True``, which numba does but does not document (``tests/test_jit.py``
checks that the files land in the stamp folder).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import shutil
import sys
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

import numba
import numba.extending

#: Every package module whose code numba compiles into the loop (it decorates with
#: :func:`jit`, :func:`jitable`, :func:`controller_jit`, :func:`cfunc` or numba's own
#: decorators), or whose module-level values compiled code freezes as constants.
#: Their files make the cache stamp.  ``tests/test_jit.py`` checks this list against
#: the sources: add a new compiled module here, in order.
COMPILED_MODULES = (
    "bbw_mj.jit",
    "bbw_mj.linkage",
    "bbw_mj.params.scenarios",
    "bbw_mj.physics.filters",
    "bbw_mj.physics.hydraulics",
    "bbw_mj.physics.kinematics",
    "bbw_mj.feel.reference",
    "bbw_mj.feel.solver",
    "bbw_mj.controllers.adaptive_feedback_linearization",
    "bbw_mj.controllers.base",
    "bbw_mj.controllers.feedback_linearization",
    "bbw_mj.controllers.open_loop",
    "bbw_mj.controllers.pid",
    "bbw_mj.controllers.state_feedback",
    "bbw_mj.rig.accessor",
    "bbw_mj.rig.native",
    "bbw_mj.rig.plant_layout",
    "bbw_mj.rig.plant_native",
    "bbw_mj.rig.sensors",
    "bbw_mj.rig.stepping",
    "bbw_mj.loop.channels",
    "bbw_mj.loop.compiled",
    "bbw_mj.loop.metrics",
)

#: Stamp folders kept under one cache root (the current one and the most recently used).
KEEP_STAMP_FOLDERS = 4


def _source_roots() -> tuple[Path, ...]:
    """bbw_mj's folder, and the controllers' folder where it lies outside it (the
    repository's controllers/, installed inside the package as ``bbw_mj.controllers``)."""
    package = Path(__file__).resolve().parent
    spec = importlib.util.find_spec("bbw_mj.controllers")  # locates it without running it
    roots = [package]
    for location in (spec.submodule_search_locations or []) if spec else []:
        path = Path(location).resolve()
        if package not in path.parents and path != package:
            roots.append(path)
    return tuple(roots)


#: The source trees of the package (bbw_mj/, and controllers/ in a checkout).
SOURCE_ROOTS = _source_roots()


def module_file(name: str) -> Path:
    """The source file of package module ``name`` (``bbw_mj.…``), found without importing it."""
    parts = name.split(".")
    if parts[:2] == ["bbw_mj", "controllers"] and len(SOURCE_ROOTS) > 1:
        base, rest = SOURCE_ROOTS[1], parts[2:]
    else:
        base, rest = SOURCE_ROOTS[0], parts[1:]
    path = base.joinpath(*rest)
    for candidate in (path.with_suffix(".py"), path / "__init__.py"):
        if candidate.is_file():
            return candidate
    raise RuntimeError(f"bbw_mj.jit.COMPILED_MODULES names {name}, which has no source file "
                       f"({path}.py): remove or rename it there")


def sources_stamp(modules: tuple[str, ...] | None = None) -> str:
    """SHA-256 over the name and bytes of each file of ``modules`` (default
    :data:`COMPILED_MODULES`) and MuJoCo's, numba's and Python's versions (compiled
    code holds offsets of MuJoCo's structs)."""
    from importlib.metadata import PackageNotFoundError, version
    h = hashlib.sha256()
    try:
        h.update(("mujoco " + version("mujoco")).encode())
    except PackageNotFoundError:  # pragma: no cover - mujoco is a dependency
        pass
    h.update(f"numba {numba.__version__} python {sys.version_info[:2]}".encode())
    for name in COMPILED_MODULES if modules is None else modules:
        h.update(name.encode() + b"\0")
        h.update(module_file(name).read_bytes())
    return h.hexdigest()


_STAMP: list[str] = []


def _stamp() -> str:
    if not _STAMP:
        _STAMP.append(sources_stamp())
    return _STAMP[0]


def user_cache_root() -> Path:
    """numba's user-wide cache folder (where numba itself caches when a source folder
    cannot be written)."""
    home = Path.home()
    if sys.platform == "darwin":
        return home / "Library" / "Caches" / "numba"
    if os.name == "nt":
        return Path(os.environ.get("LOCALAPPDATA", home / "AppData" / "Local")) / "numba" / "Cache"
    return Path(os.environ.get("XDG_CACHE_HOME") or home / ".cache") / "numba"


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


def _prune(root: Path, current: Path) -> None:
    """Remove all but the :data:`KEEP_STAMP_FOLDERS` most recently used stamp folders of
    ``root`` (``current`` is kept)."""
    try:
        folders = [p for p in root.glob("bbw_mj-*") if p.is_dir() and p != current]
        folders.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return
    for old in folders[KEEP_STAMP_FOLDERS - 1:]:
        shutil.rmtree(old, ignore_errors=True)


def _stamp_folder(roots) -> Path | None:
    """``ROOT/bbw_mj-STAMP`` in the first of ``roots`` (None: not set) that can be
    written, marked as used now; None if none can."""
    name = f"bbw_mj-{_stamp()[:16]}"
    for root in roots:
        if root is None:
            continue
        folder = Path(root) / name
        existed = folder.is_dir()
        if not _writable(folder):
            continue
        try:
            os.utime(folder)                          # "used now", for the pruning
        except OSError:
            pass
        if not existed:
            _prune(folder.parent, folder)
        return folder
    return None


def _user_cache_dir_setting() -> str:
    """``NUMBA_CACHE_DIR`` as numba read it (environment or ``.numba_config.yaml``),
    not as :func:`_cache_folder_for` sets it while it decorates."""
    return _SET_ASIDE[0] if _SET_ASIDE else numba.config.CACHE_DIR


_FOLDERS: dict[str, Path | None] = {}
_SET_ASIDE: list[str] = []                    # the settings _cache_folder_for replaced


def cache_dir() -> Path | None:
    """The folder where the package's compiled code (the sample loop) is cached, for
    these compiled sources; None if no folder can be written (then nothing is cached)."""
    if "package" not in _FOLDERS:
        _FOLDERS["package"] = _stamp_folder(
            (_user_cache_dir_setting() or None, SOURCE_ROOTS[0] / "__pycache__",
             user_cache_root()))
    return _FOLDERS["package"]


def law_cache_dir(py_file: str | Path, module: str) -> Path | None:
    """Where a :func:`controller_jit` function of module ``module``, defined in
    ``py_file``, is cached: under ``NUMBA_CACHE_DIR``, else the file's ``__pycache__``,
    else numba's user-wide folder, the package's stamp folder and in it one folder per
    module name (numba rebuilds a cached function's globals by importing its module by
    name: a file run as a script, ``__main__``, and imported elsewhere must not share
    entries); None if none can be written."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", module)[:80]
    here = Path(py_file).resolve().parent
    key = f"law {here} {safe}"
    if key not in _FOLDERS:
        folder = _stamp_folder((_user_cache_dir_setting() or None, here / "__pycache__",
                                user_cache_root()))
        if folder is not None and not _writable(folder / f"law-{safe}"):
            folder = None
        _FOLDERS[key] = None if folder is None else folder / f"law-{safe}"
    return _FOLDERS[key]


_CONFIG_LOCK = threading.RLock()


@contextmanager
def _cache_folder_for(folder: Path):
    """numba caches the functions decorated inside this block in ``folder``.

    The one reach beyond numba's documented options: ``numba.config.CACHE_DIR`` is
    assigned (the programmatic form of ``NUMBA_CACHE_DIR``; numba documents that form
    for its other settings) and restored; numba fixes a function's cache folder when
    ``cache=True`` is applied, so only these functions are affected."""
    with _CONFIG_LOCK:
        before = numba.config.CACHE_DIR
        _SET_ASIDE.append(before)
        numba.config.CACHE_DIR = str(folder)
        try:
            yield
        finally:
            numba.config.CACHE_DIR = before
            _SET_ASIDE.pop()


def module_name(py_file: str | Path) -> str | None:
    """The package module name of ``py_file`` (``bbw_mj.…``), or None outside the package."""
    path = Path(py_file).resolve()
    for i, root in enumerate(SOURCE_ROOTS):
        if root in path.parents:
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            return ".".join(("bbw_mj", *(("controllers",) if i else ()), *parts))
    return None


def _package_module(fn) -> str | None:
    """``fn``'s package module, or None outside the package; a package module that is
    not in :data:`COMPILED_MODULES` raises (its edits would not reach the stamp)."""
    module = module_name(fn.__code__.co_filename)
    if module is not None and module not in COMPILED_MODULES:
        raise RuntimeError(f"{module} compiles {fn.__qualname__} but is not in "
                           f"bbw_mj.jit.COMPILED_MODULES (the cache stamp): add \"{module}\"")
    return module


def _compiled(decorate, fn, *, law: bool = False):
    """``decorate(fn, cache)``: with numba's cache in the stamp folder for ``fn``, or
    numba's own cache for a function outside the package (not a law)."""
    if law:
        folder = law_cache_dir(fn.__code__.co_filename, fn.__module__)
    elif _package_module(fn) is not None:
        folder = cache_dir()
    else:
        return decorate(fn, True)
    if folder is None:                            # nothing can be written: compile each time
        return decorate(fn, False)
    with _cache_folder_for(folder):
        return decorate(fn, True)


def jit(fn):
    """``fn`` compiled in nopython mode, cached on disk, releasing the GIL."""
    return _compiled(lambda f, cache: numba.njit(cache=cache, nogil=True)(f), fn)


def cfunc(signature):
    """A decorator: ``fn`` as a C callback of ``signature`` (``numba.cfunc``), cached on
    disk like :func:`jit`."""
    return lambda fn: _compiled(lambda f, cache: numba.cfunc(signature, cache=cache)(f), fn)


def controller_jit(fn):
    """``fn`` compiled as :func:`jit` does, for a compiled controller's law written
    outside the package: cached beside its own file (:func:`law_cache_dir`), stamped by
    that file (numba's stamp) and by the package's compiled sources (the folder), since
    a law inlines package functions, e.g. the kinematics."""
    return _compiled(lambda f, cache: numba.njit(cache=cache, nogil=True)(f), fn, law=True)


def jitable(fn):
    """``fn`` unchanged for Python, and compiled inline where compiled code calls it
    (numba's ``register_jitable``): for the pure equations shared by both paths."""
    _package_module(fn)
    return numba.extending.register_jitable(fn)


def _marker(directory: Path, controller: str) -> Path:
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", controller)[:80]
    return directory / f"{safe}.compiled"


def is_compiled(controller: str) -> bool:
    """Whether the sample loop of these sources has run ``controller`` (its registry name)
    from the cache (:func:`mark_compiled` was called in this :func:`cache_dir`)."""
    directory = cache_dir()
    return directory is not None and _marker(directory, controller).exists()


_MARKED: set[str] = set()


def mark_compiled(controller: str) -> None:
    """Record (once per process) that the sample loop of these sources, with
    ``controller``, is compiled into :func:`cache_dir`."""
    if controller in _MARKED:
        return
    _MARKED.add(controller)
    directory = cache_dir()
    if directory is not None:
        try:
            _marker(directory, controller).touch()
        except OSError:                           # a cache that cannot be written: no marker
            pass
