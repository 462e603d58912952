"""Live: the embedded llama.cpp model answers a structured-output call with log-probs."""

from __future__ import annotations

import json

import pytest

from worldevolver.lm import configure_cache, field_confidence, make_lm
from worldevolver.lm.local import render_gemma_chat

pytestmark = pytest.mark.live

SCHEMA = {"type": "object", "properties": {"next_observation": {"type": "string", "maxLength": 80}},
          "required": ["next_observation"]}


def test_structured_output_with_logprobs(tmp_path):
    configure_cache("live", tmp_path)
    lm = make_lm("local/gemma-3-270m", max_tokens=48)
    outputs = lm(
        messages=[{"role": "user", "content": "You are at fridge 1. Action: open fridge 1. "
                                              "Reply as JSON with key next_observation."}],
        logprobs=True,
        response_format={"type": "json_schema", "json_schema": {"name": "obs", "schema": SCHEMA}},
    )
    text = outputs[0]["text"]
    value = json.loads(text)["next_observation"]
    conf = field_confidence(outputs[0]["logprobs"], value, marker='"next_observation"')
    assert conf.source == "logprobs"
    assert 0.0 < conf.q <= 1.0
    assert conf.n_tokens < len(outputs[0]["logprobs"].content), "JSON scaffolding must be excluded"


def test_completion_form_is_continued_verbatim(tmp_path):
    configure_cache("live", tmp_path)
    lm = make_lm("local/gemma-3-270m", max_tokens=8)
    out = lm(messages=[{"role": "user", "content": "1, 2, 3, 4,"}], extra_body={"prompt_format": "completion"},
             stop=["\n"])
    assert out[0].strip().startswith("5")


def test_gemma_chat_rendering():
    prompt = render_gemma_chat([{"role": "system", "content": "Be brief."}, {"role": "user", "content": "Hi"},
                                {"role": "assistant", "content": "Hello"}, {"role": "user", "content": "Bye"}])
    assert prompt == ("<start_of_turn>user\nBe brief.\n\nHi<end_of_turn>\n<start_of_turn>model\nHello<end_of_turn>\n"
                      "<start_of_turn>user\nBye<end_of_turn>\n<start_of_turn>model\n")
