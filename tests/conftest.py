"""Shared test fixtures: every test starts from clean DSPy settings and cache."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _reset_dspy(tmp_path, monkeypatch):
    """Reset DSPy's global settings and cache around each test."""
    import dspy

    saved_cache = dspy.cache
    monkeypatch.setenv("DSPY_CACHEDIR", str(tmp_path / "dspy_cache"))
    dspy.configure_cache(enable_disk_cache=False, enable_memory_cache=False)
    with dspy.context(lm=None, adapter=None):
        yield
    dspy.cache = saved_cache
