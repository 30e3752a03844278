"""Shared fixtures: the reference testbed and helpers to write parameter files."""

from __future__ import annotations

import pytest

from bbw_mj.params.testbed import load_testbed, models_dir


@pytest.fixture(scope="session")
def reference_testbed():
    return load_testbed("reference")


@pytest.fixture(scope="session")
def reference_toml_text():
    return (models_dir() / "testbeds" / "reference.toml").read_text()
