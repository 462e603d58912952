"""CPU probing lives in worldevolver.lm.hardware; the old import paths still resolve to it."""

from __future__ import annotations

from worldevolver.lm import FATAL_ERRORS, CorruptCacheError, ProviderError, ReplayMissError, hardware, local


def test_names_stay_importable_from_local():
    assert local.cpu_flags is hardware.cpu_flags
    assert local.use_extra_buffer_types is hardware.use_extra_buffer_types
    from worldevolver.lm.local import DEFAULT_LOCAL_MODEL, LOCAL_MODELS, PROVIDER, LocalEngine, get_engine  # noqa: F401

    assert f"{PROVIDER}/gemma-3-270m" == DEFAULT_LOCAL_MODEL and "gemma-3-270m" in LOCAL_MODELS


def test_extra_buffer_types_follow_the_setting_then_the_cpu(monkeypatch):
    monkeypatch.setenv("WORLDEVOLVER_LLAMA_EXTRA_BUFTS", "0")
    assert not hardware.use_extra_buffer_types()
    monkeypatch.setenv("WORLDEVOLVER_LLAMA_EXTRA_BUFTS", "1")
    assert hardware.use_extra_buffer_types()
    monkeypatch.delenv("WORLDEVOLVER_LLAMA_EXTRA_BUFTS")
    monkeypatch.setattr(hardware, "cpu_flags", lambda: {"avx2", "amx_tile"})
    assert not hardware.use_extra_buffer_types()
    monkeypatch.setattr(hardware, "cpu_flags", lambda: {"avx2"})
    assert hardware.use_extra_buffer_types()


def test_cpu_flags_is_a_set_of_words():
    flags = hardware.cpu_flags()
    assert isinstance(flags, set) and all(isinstance(f, str) and " " not in f for f in flags)


def test_fatal_errors_sit_beside_the_errors_they_list():
    assert (ReplayMissError, CorruptCacheError, ProviderError, KeyboardInterrupt) == FATAL_ERRORS
