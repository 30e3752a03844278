"""The compile cache of the per-sample blocks (bbw_mj.jit): one folder per version of the
compiled sources (bbw_mj.jit.COMPILED_MODULES), so a caller compiled against an edited
callee in another file is not reused, and an edit of any other file keeps the cache."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

from bbw_mj import jit as jit_module
from bbw_mj.physics.filters import state_variable_filter_step

ROOT = Path(__file__).resolve().parents[1]

# -- which modules are compiled sources ------------------------------------------------
#: Decorators that compile a function (or inline it into compiled code), by name, when
#: imported from one of DECORATOR_HOMES or used as ``numba.<name>``.
DECORATORS = {"jit", "jitable", "controller_jit", "cfunc", "njit", "intrinsic",
              "register_jitable", "overload", "overload_method", "overload_attribute",
              "generated_jit", "vectorize", "guvectorize", "stencil", "jitclass"}
DECORATOR_HOMES = ("bbw_mj.jit", "bbw_mj.controllers.base", "numba")
#: numba's decorators that keep a cache of their own (anything but an inlined helper):
#: in the package they go through bbw_mj.jit, or the stamp does not reach their cache.
CACHING = {"jit", "njit", "cfunc", "generated_jit", "vectorize", "guvectorize", "stencil",
           "jitclass"}
#: Package modules that still apply numba's caching decorators directly, with why.
DIRECT_NUMBA: dict[str, str] = {}


def _package_modules() -> dict[str, Path]:
    return {jit_module.module_name(p): p for root in jit_module.SOURCE_ROOTS
            for p in sorted(root.rglob("*.py"))}


class _Source:
    """One module's syntax: its imports, top-level assignments and compiled functions."""

    def __init__(self, path: Path):
        self.tree = ast.parse(path.read_text(), str(path))
        self.imports: dict[str, tuple[str, str | None]] = {}   # name → (module, name or None)
        self.numba_names: set[str] = set()
        self.assigned: dict[str, ast.AST] = {}
        for node in self.tree.body:
            if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
                for target in (node.targets if isinstance(node, ast.Assign) else [node.target]):
                    for n in ast.walk(target):
                        if isinstance(n, ast.Name):
                            self.assigned[n.id] = node.value
        for node in ast.walk(self.tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for a in node.names:
                    self.imports[a.asname or a.name] = (node.module, a.name)
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] == "numba":
                        self.numba_names.add(a.asname or "numba")
                    self.imports[a.asname or a.name.split(".")[0]] = (
                        a.name if a.asname else a.name.split(".")[0], None)

    def decorator(self, node) -> str | None:
        """The decorator's name if ``node`` is one of DECORATORS (or a call of one)."""
        if isinstance(node, ast.Call):
            return self.decorator(node.func)
        if isinstance(node, ast.Name):
            home, name = self.imports.get(node.id, ("", None))
            if name in DECORATORS and any(home == h or home.startswith(h + ".")
                                          for h in DECORATOR_HOMES):
                return name
        if isinstance(node, ast.Attribute) and node.attr in DECORATORS:
            base = node.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id in self.numba_names:
                return "numba." + node.attr
        return None

    def decorators_used(self) -> set[str]:
        return {d for n in ast.walk(self.tree) if isinstance(n, (ast.Name, ast.Attribute))
                for d in [self.decorator(n)] if d}

    def compiled_bodies(self) -> list[ast.AST]:
        defs = {n.name: n for n in ast.walk(self.tree) if isinstance(n, ast.FunctionDef)}
        bodies = [d for d in defs.values() if any(self.decorator(x) for x in d.decorator_list)]
        bodies += [defs[a.id] for n in ast.walk(self.tree)               # jit(f), cfunc(s)(f)
                   if isinstance(n, ast.Call) and self.decorator(n.func)
                   for a in n.args if isinstance(a, ast.Name) and a.id in defs]
        return bodies


def _names(node) -> set[str]:
    """Names read in ``node``: ``a`` and, for ``a.b.c``, also ``a.b`` and ``a.b.c``."""
    out = set()
    for n in ast.walk(node):
        if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load):
            out.add(n.id)
        elif isinstance(n, ast.Attribute):
            parts, x = [], n
            while isinstance(x, ast.Attribute):
                parts.append(x.attr)
                x = x.value
            if isinstance(x, ast.Name):
                parts = [x.id, *reversed(parts)]
                out.update(".".join(parts[:k]) for k in range(2, len(parts) + 1))
    return out


def compiled_sources() -> tuple[set[str], set[str], dict[str, set[str]]]:
    """(modules that compile, every module compiled code depends on, {module: numba's
    caching decorators it applies directly}), read from the package's sources: a module
    that compiles, and each package module a compiled function's names lead to (an
    imported callee or constant, or a module-level constant computed from one)."""
    files = _package_modules()
    sources: dict[str, _Source] = {}
    needed: set[str] = set()
    seen: set[tuple[str, str]] = set()

    def source(module: str) -> _Source:
        if module not in sources:
            sources[module] = _Source(files[module])
        return sources[module]

    def follow(module: str, name: str) -> None:
        if (module, name) in seen:
            return
        seen.add((module, name))
        src = source(module)
        head, *rest = name.split(".")
        if head in src.imports:
            home, imported = src.imports[head]
            if imported is None:                             # import a.b [as x]; x.rest
                full = ".".join([home, *rest]).split(".")
                for k in range(len(full), 0, -1):
                    if ".".join(full[:k]) in files:
                        needed.add(".".join(full[:k]))
                        break
            elif f"{home}.{imported}" in files:              # from a import submodule
                needed.add(f"{home}.{imported}")
                if rest:
                    follow(f"{home}.{imported}", ".".join(rest))
            elif home in files:
                needed.add(home)
                follow(home, imported)
        elif head in src.assigned:                           # a constant computed here
            for n in _names(src.assigned[head]):
                follow(module, n)

    compiling, direct = set(), {}
    for module in files:
        used = source(module).decorators_used()
        if not used:
            continue
        compiling.add(module)
        needed.add(module)
        caching = {d for d in used if d.startswith("numba.") and d[6:] in CACHING}
        if caching and module != "bbw_mj.jit":
            direct[module] = caching
        for body in source(module).compiled_bodies():
            for n in _names(body):
                follow(module, n)
    return compiling, needed, direct


def test_the_stamp_lists_every_compiled_source():
    """COMPILED_MODULES is exactly the package's compiled sources: each module that
    compiles a function, and each module whose callees or constants compiled code reads."""
    compiling, needed, _ = compiled_sources()
    listed = set(jit_module.COMPILED_MODULES)
    assert len(listed) == len(jit_module.COMPILED_MODULES), "a module is listed twice"
    missing, extra = sorted(needed - listed), sorted(listed - needed)
    assert not missing, ("compiled code reads these modules but the cache stamp does not: add "
                         + ", ".join(f'"{m}"' for m in missing)
                         + " to bbw_mj.jit.COMPILED_MODULES")
    assert not extra, ("bbw_mj.jit.COMPILED_MODULES lists modules no compiled code reads: "
                       "remove " + ", ".join(f'"{m}"' for m in extra))
    assert {"bbw_mj.loop.compiled", "bbw_mj.rig.stepping", "bbw_mj.loop.channels",
            "bbw_mj.physics.hydraulics"} <= listed <= set(_package_modules())
    assert not any(m.startswith(("bbw_mj.cli", "bbw_mj.plots", "bbw_mj.runs",
                                 "bbw_mj.studies", "bbw_mj.logs")) for m in listed)


def test_the_source_reader_sees_each_kind_of_dependency(tmp_path, monkeypatch):
    """The reader behind the list test: a decorated module, a callee and a constant
    imported from modules that do not compile, a constant computed from an import."""
    pkg = tmp_path / "bbw_mj"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "slots.py").write_text("TABLE = {'x': 3}\n")
    (pkg / "limits.py").write_text("LIMIT = 2.0\n")
    (pkg / "sub" / "helpers.py").write_text("from bbw_mj.jit import jitable\n"
                                            "@jitable\ndef twice(x):\n    return 2 * x\n")
    (pkg / "unused.py").write_text("VALUE = 1\n")
    (pkg / "cli.py").write_text("from bbw_mj.jit import cache_dir\n")
    (pkg / "block.py").write_text(
        "import numba\nfrom bbw_mj.jit import jit\nfrom bbw_mj.slots import TABLE\n"
        "from bbw_mj.limits import LIMIT\nfrom bbw_mj.sub import helpers\n"
        "from bbw_mj.unused import VALUE\nX = TABLE['x']\n"
        "@jit\ndef f(a):\n    return helpers.twice(a[X]) + LIMIT\n"
        "def python_only():\n    return VALUE\n"
        "g = numba.njit(cache=True)(python_only)\n")
    monkeypatch.setattr(jit_module, "SOURCE_ROOTS", (pkg,))
    compiling, needed, direct = compiled_sources()
    assert compiling == {"bbw_mj.block", "bbw_mj.sub.helpers"}
    assert needed == compiling | {"bbw_mj.slots", "bbw_mj.limits", "bbw_mj.unused"}
    assert direct == {"bbw_mj.block": {"numba.njit"}}


def test_package_modules_compile_through_bbw_mj_jit():
    """numba's own caching decorators in the package bypass the stamp folder (their cache
    is stamped by their own file only): each such use is listed here with its fix."""
    _, _, direct = compiled_sources()
    assert set(direct) == set(DIRECT_NUMBA), (
        f"modules applying numba's caching decorators directly: {sorted(direct)}; use "
        "bbw_mj.jit.jit / cfunc instead (and update DIRECT_NUMBA in this test)")


def test_a_compiling_module_missing_from_the_list_is_refused():
    """jit and jitable refuse a package module the stamp does not cover, naming it."""
    fake = jit_module.SOURCE_ROOTS[0] / "cli" / "compiled_here.py"     # never written
    namespace: dict = {"__name__": "bbw_mj.cli.compiled_here"}
    exec(compile("def f(x):\n    return x\n", str(fake), "exec"), namespace)
    for decorator in (jit_module.jit, jit_module.jitable):
        with pytest.raises(RuntimeError, match='add "bbw_mj.cli.compiled_here"'):
            decorator(namespace["f"])
    assert not fake.exists()


# -- the stamp ---------------------------------------------------------------------------
def test_the_stamp_follows_the_compiled_sources_only(tmp_path, monkeypatch):
    pkg = tmp_path / "bbw_mj"
    (pkg / "cli").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "b.py").write_text("y = 2\n")
    (pkg / "cli" / "c.py").write_text("z = 3\n")
    monkeypatch.setattr(jit_module, "SOURCE_ROOTS", (pkg,))
    listed = ("bbw_mj.a", "bbw_mj.b")
    before = jit_module.sources_stamp(listed)
    (pkg / "cli" / "c.py").write_text("z = 3  # a comment\n")          # not compiled
    (pkg / "d.py").write_text("")
    assert jit_module.sources_stamp(listed) == before
    (pkg / "b.py").write_text("y = 2  # a comment\n")                  # another compiled file
    assert jit_module.sources_stamp(listed) != before
    with pytest.raises(RuntimeError, match="bbw_mj.gone"):
        jit_module.sources_stamp(("bbw_mj.gone",))


def test_the_installed_and_the_checkout_names_agree():
    """Module names from files: the controllers' folder is bbw_mj.controllers in both."""
    for name in jit_module.COMPILED_MODULES:
        assert jit_module.module_name(jit_module.module_file(name)) == name
    assert jit_module.module_name(__file__) is None


# -- where the cache goes ---------------------------------------------------------------
@pytest.fixture
def fresh_folders(monkeypatch):
    """bbw_mj.jit choosing its folders again (it does so once per process)."""
    monkeypatch.setattr(jit_module, "_FOLDERS", {})
    monkeypatch.setattr(jit_module, "_MARKED", set())


def test_the_cache_goes_where_it_can_be_written(tmp_path, monkeypatch, fresh_folders):
    """NUMBA_CACHE_DIR first (as numba itself), the package's own __pycache__ next, and
    numba's user-wide folder when the package cannot be written (a read-only install);
    in each, the folder of this stamp."""
    name = f"bbw_mj-{jit_module.sources_stamp()[:16]}"
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "chosen"))
    assert jit_module.cache_dir() == tmp_path / "chosen" / name
    monkeypatch.setattr(jit_module, "_FOLDERS", {})
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    monkeypatch.setattr(jit_module, "_prune", lambda root, current: None)   # not the tree's
    package = jit_module.SOURCE_ROOTS[0]
    writable = jit_module._writable
    monkeypatch.setattr(jit_module, "_writable", lambda folder: (
        False if package in folder.parents else writable(folder)))       # nothing written
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    if sys.platform.startswith("linux"):
        assert jit_module.cache_dir() == tmp_path / "xdg" / "numba" / name
    monkeypatch.setattr(jit_module, "_FOLDERS", {})
    monkeypatch.setattr(jit_module, "_writable", lambda folder: package in folder.parents)
    assert jit_module.cache_dir() == package / "__pycache__" / name
    monkeypatch.setattr(jit_module, "_FOLDERS", {})
    monkeypatch.setattr(jit_module, "_writable", lambda folder: False)
    assert jit_module.cache_dir() is None


def test_package_functions_are_cached_in_the_stamp_folder(tmp_path):
    """numba fixes a function's cache folder when it is decorated: the package's compiled
    code lands in cache_dir(), a function outside the package where numba puts it, and
    numba's setting is left as the user made it."""
    from bbw_mj.controllers.base import saturate_compiled
    assert saturate_compiled(2.0) == 1.0
    where = jit_module.cache_dir()
    assert where is not None and list(where.rglob("base.saturate-*.nbi"))
    assert numba.config.CACHE_DIR == os.environ.get("NUMBA_CACHE_DIR", "")

    outside = tmp_path / "elsewhere.py"
    outside.write_text("def f(x):\n    return x + 1.0\n")
    namespace: dict = {"__name__": "elsewhere"}
    exec(compile(outside.read_text(), str(outside), "exec"), namespace)
    f = jit_module.jit(namespace["f"])
    assert f(1.0) == 2.0
    assert not list(where.rglob("elsewhere.*"))
    numba_s = Path(os.environ.get("NUMBA_CACHE_DIR") or tmp_path / "__pycache__")
    assert list(numba_s.rglob("elsewhere.f-1.*.nbi"))


def test_a_package_c_callback_is_cached_in_the_stamp_folder():
    """bbw_mj.jit.cfunc: numba.cfunc with the package's cache (here a function compiled
    as if it were written in rig/plant_native.py, a listed module)."""
    from numba import types
    home = jit_module.module_file("bbw_mj.rig.plant_native")
    namespace: dict = {"__name__": "bbw_mj.rig.plant_native"}
    exec(compile("def _cfunc_probe_of_test_jit(x):\n    return x * 2.0\n", str(home), "exec"),
         namespace)
    probe = jit_module.cfunc(types.float64(types.float64))(namespace["_cfunc_probe_of_test_jit"])
    assert probe.ctypes(1.5) == 3.0
    assert list(jit_module.cache_dir().rglob("plant_native._cfunc_probe_of_test_jit-*.nbi"))
    assert numba.config.CACHE_DIR == os.environ.get("NUMBA_CACHE_DIR", "")


def test_old_stamp_folders_are_pruned(tmp_path, monkeypatch, fresh_folders):
    """A new stamp folder keeps the KEEP_STAMP_FOLDERS - 1 most recently used others."""
    for i in range(6):
        old = tmp_path / f"bbw_mj-old{i}"
        old.mkdir()
        os.utime(old, (1e9 + i, 1e9 + i))
    (tmp_path / "other").mkdir()                                        # not ours: kept
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    current = jit_module.cache_dir()
    kept = sorted(p.name for p in tmp_path.iterdir())
    assert kept == sorted([current.name, "bbw_mj-old3", "bbw_mj-old4", "bbw_mj-old5", "other"])


def test_the_compiled_marker_follows_the_stamp(tmp_path, monkeypatch, fresh_folders):
    """is_compiled(controller) is true once mark_compiled ran for that controller with these
    sources in that folder, and false for another controller or another stamp (an
    upgrade)."""
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    assert not jit_module.is_compiled("pid")
    jit_module.mark_compiled("pid")
    assert jit_module.is_compiled("pid") and not jit_module.is_compiled("state-feedback")
    jit_module.mark_compiled("a user's/controller")           # any name: a safe file name
    assert jit_module.is_compiled("a user's/controller")
    monkeypatch.setattr(jit_module, "_STAMP", ["another version of the sources"])
    monkeypatch.setattr(jit_module, "_FOLDERS", {})
    assert not jit_module.is_compiled("pid")


@pytest.mark.parametrize("controller", ["adaptive-feedback-linearization", "pid"])
def test_a_warm_run_does_not_say_it_compiles(tmp_path, controller):
    """Once a controller's loop has run from this installation's cache, the next run of it
    prints nothing about compiling (the first one may: a cold cache)."""
    argv = [sys.executable, "-m", "bbw_mj.cli", "run", "--controller", controller,
            "--duration", "0.01", "--quiet", "--no-plots", "--scene-rate", "0"]
    for i in range(2):
        done = subprocess.run([*argv, "--out", str(tmp_path / f"r{i}")], capture_output=True,
                              text=True, timeout=600)
        assert done.returncode == 0, done.stderr
    assert "compiling the sample loop" not in done.stderr, done.stderr


# -- a copy of the package, edited --------------------------------------------------------
_RUN = """
import importlib.util, sys
spec = importlib.util.spec_from_file_location("law_example", "law_example.py")
law = sys.modules[spec.name] = importlib.util.module_from_spec(spec)
spec.loader.exec_module(law)
import bbw_mj, bbw_mj.jit
assert bbw_mj.__file__.startswith(sys.argv[1]), bbw_mj.__file__
from bbw_mj import load_testbed, load_feel_profile, simulate
from bbw_mj.params.scenarios import BUILTIN
from bbw_mj.runs.spec import RunSpec                       # a module that is not compiled
tb = load_testbed("reference")
controller = law.PositionPD(tb, 1e-4, kp=20.0, kff_extend=1.0, kff_retract=1.0)
if sys.argv[2] == "loop":
    r = simulate(tb, load_feel_profile("conventional"), BUILTIN["fast-apply"], controller,
                 duration=0.002)
    assert r.info["compiled"]
else:                                   # the law and one package function, not the loop
    controller.compiled_functions()
    from bbw_mj.physics.kinematics import LeverKinematics, kin_piston_position
    kin_piston_position(LeverKinematics.from_testbed(tb).params_array, 0.0)
print(bbw_mj.jit.cache_dir())
"""


def _cache_files(*folders: Path) -> dict[str, int]:
    return {str(p): p.stat().st_mtime_ns for f in folders for p in f.rglob("*")
            if p.suffix in (".nbi", ".nbc")}


def _append(path: Path, text: str) -> None:
    path.write_text(path.read_text() + text)


def test_an_edit_recompiles_only_when_it_is_in_a_compiled_source(tmp_path):
    """A copy of the package and of a user's law, cached in their own __pycache__: after a
    comment edit in modules that are not compiled (the command line, the plots, a run
    spec) the next process compiles nothing and writes no cache file; after a comment
    edit in a compiled source (the hydraulics, only ever inlined into other files'
    functions) a function of another file and the law compile again, in a new folder."""
    pkg = tmp_path / "pkg"
    ignore = shutil.ignore_patterns("__pycache__")
    shutil.copytree(ROOT / "bbw_mj", pkg / "bbw_mj", ignore=ignore)
    shutil.copytree(ROOT / "controllers", pkg / "bbw_mj" / "controllers", ignore=ignore)
    shutil.copytree(ROOT / "models", pkg / "bbw_mj" / "models", ignore=ignore)
    shutil.copy(ROOT / "examples" / "compiled_controller.py", tmp_path / "law_example.py")
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH", "BBW_MJ_MODELS")}
    env["PYTHONPATH"] = str(pkg)

    def run(what: str) -> Path:
        done = subprocess.run([sys.executable, "-c", _RUN, str(pkg), what], cwd=tmp_path,
                              env=env, capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stderr
        return Path(done.stdout.split()[-1])

    first = run("loop")                                          # the one cold compile
    assert first.parent == pkg / "bbw_mj" / "__pycache__"
    law_root = tmp_path / "__pycache__"
    cold = _cache_files(first.parent, law_root)
    assert any("compiled.run_samples" in p for p in cold)
    assert any(f"{law_root / first.name}/law-law_example/" in p and "pd_update" in p
               for p in cold), sorted(cold)

    _append(pkg / "bbw_mj" / "cli" / "common.py", "# a comment\n")
    _append(pkg / "bbw_mj" / "plots" / "feel.py", "# a comment\n")
    _append(pkg / "bbw_mj" / "runs" / "spec.py", "# a comment\n")
    assert run("loop") == first
    assert _cache_files(first.parent, law_root) == cold, "a process recompiled"

    _append(pkg / "bbw_mj" / "physics" / "hydraulics.py", "# a comment\n")
    second = run("law")
    assert second != first and second.parent == first.parent
    now = _cache_files(first.parent, law_root)
    assert {p: t for p, t in now.items() if p in cold} == cold   # the old folder is kept
    new = [p for p in now if p not in cold]
    assert any(p.startswith(str(second)) and "kin_piston_position" in p for p in new), new
    assert any(f"{law_root / second.name}/law-law_example/" in p and "pd_update" in p
               for p in new), new
