"""The compile cache of the per-sample blocks (bbw_mj.jit): stamped by all of the package's
sources, so a caller compiled against an edited callee in another file is not reused."""

from __future__ import annotations

from numba.core.caching import CacheImpl

from bbw_mj import jit as jit_module
from bbw_mj.physics.filters import state_variable_filter_step


def test_package_functions_use_the_source_hash_stamp():
    locator_class = jit_module._PackageCacheLocator
    assert CacheImpl._locator_classes[0] is locator_class
    py = state_variable_filter_step.py_func
    locator = locator_class.from_function(py, py.__code__.co_filename)
    assert locator is not None
    assert locator.get_source_stamp() == jit_module.sources_stamp()


def test_functions_outside_the_package_keep_numba_s_own_stamp(tmp_path):
    outside = tmp_path / "elsewhere.py"
    outside.write_text("def f(x):\n    return x\n")
    namespace: dict = {}
    exec(compile(outside.read_text(), str(outside), "exec"), namespace)
    assert jit_module._PackageCacheLocator.from_function(namespace["f"], str(outside)) is None


def test_the_stamp_follows_every_source_file(tmp_path, monkeypatch):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "b.py").write_text("y = 2\n")
    monkeypatch.setattr(jit_module, "SOURCE_ROOTS", (pkg,))
    before = jit_module.sources_stamp()
    (pkg / "b.py").write_text("y = 3\n")          # another file than the caller's
    assert jit_module.sources_stamp() != before
