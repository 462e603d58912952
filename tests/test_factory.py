"""The model-string factory: paper defaults, litellm engine, local provider registration, clear errors."""

from __future__ import annotations

import litellm
import pytest

from worldevolver.lm import LMConfig, make_lm


def test_paper_defaults_and_litellm_engine():
    lm = make_lm("openai/gpt-4o-mini")
    assert lm.engine == "litellm"
    assert lm.kwargs["temperature"] == 0.0
    assert lm.kwargs["top_p"] == 0.5
    assert lm.kwargs["seed"] == 42


def test_overrides_and_config_object():
    lm = make_lm(LMConfig(model="hosted_vllm/qwen", api_base="http://localhost:8000/v1"), temperature=0.3)
    assert lm.kwargs["api_base"] == "http://localhost:8000/v1"
    assert lm.kwargs["temperature"] == 0.3


def test_hosted_vllm_requires_api_base():
    with pytest.raises(ValueError, match="api_base"):
        make_lm("hosted_vllm/qwen")


def test_local_model_registers_custom_provider():
    make_lm("local/gemma-3-270m")
    assert any(p["provider"] == "local" for p in litellm.custom_provider_map)


def test_unknown_config_field_rejected():
    with pytest.raises(ValueError):
        make_lm("openai/x", temprature=0.1)
