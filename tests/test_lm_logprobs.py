"""Log-probs across providers: what each request carries, refused parameters, response shapes, sentinels."""

from __future__ import annotations

import math
import warnings

import dspy
import litellm
import pytest
from fake_provider import install_fake_provider

from worldevolver.lm import (
    ReplayMissError,
    backbone,
    calls,
    configure_cache,
    field_confidence,
    make_lm,
    normalize_logprobs,
)
from worldevolver.lm.backbone import BackboneLM, logprobs_available, refusal_of, refused_params
from worldevolver.lm.confidence import TokenLogprob, span_confidence
from worldevolver.lm.replay import request_key

TEXT = "You open it."
TOKENS = ["You", " open", " it", "."]


@pytest.fixture(autouse=True)
def fresh_registry(monkeypatch):
    """Each test starts with no refused parameters and no announced model."""
    monkeypatch.setattr(backbone, "_refused", {})
    monkeypatch.setattr(calls, "_warned_no_logprobs", set())


def call(lm, content: str = "hi", **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return lm(messages=[{"role": "user", "content": content}], **kwargs)


def mock(logprobs=None, text: str = TEXT) -> dict:
    choice = {"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": text}}
    if logprobs is not None:
        choice["logprobs"] = logprobs
    usage = {"prompt_tokens": 9, "completion_tokens": 4, "total_tokens": 13}
    return {"choices": [choice], "model": "m", "usage": usage}


CHAT = {"content": [{"token": t, "logprob": -0.1 * (i + 1), "bytes": list(t.encode()), "top_logprobs": []}
                    for i, t in enumerate(TOKENS)]}
LEGACY = {"tokens": TOKENS, "token_logprobs": [-0.1, -0.2, -0.3, -0.4], "text_offset": [40, 43, 48, 51]}
VLLM = {"content": [{"token": t, "logprob": -9999.0 if t == " it" else -0.1 * (i + 1), "bytes": list(t.encode()),
                     "top_logprobs": [{"token": t, "logprob": -0.1, "bytes": None}]} for i, t in enumerate(TOKENS)]}


# --- what the request carries ---------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["openai/gpt-4o-mini", "hosted_vllm/google/gemma-3-27b-it"])
def test_top_logprobs_is_added_where_the_provider_takes_it(tmp_path, model):
    configure_cache("live", tmp_path)
    lm = make_lm(model, api_key="sk-test", api_base="http://127.0.0.1:9/v1")
    call(lm, logprobs=True, mock_response=mock(CHAT))
    assert lm.history[-1]["kwargs"]["top_logprobs"] == 1
    call(lm, mock_response=mock())
    assert "top_logprobs" not in lm.history[-1]["kwargs"], "only when log-probs are asked for"
    call(lm, logprobs=True, top_logprobs=5, mock_response=mock(CHAT))
    assert lm.history[-1]["kwargs"]["top_logprobs"] == 5, "an explicit value is kept"


def test_local_requests_and_their_replay_keys_are_unchanged(tmp_path):
    """The request (hence the record/replay key) of a local/ call is what a plain dspy.LM sends."""
    configure_cache("replay", tmp_path)  # an empty store: every call is a miss that shows its request
    requests = []
    for cls in (BackboneLM, dspy.LM):
        lm = make_lm("local/gemma-3-270m")
        if cls is dspy.LM:
            lm = dspy.LM(lm.model, engine="litellm", cache=True, num_retries=lm.num_retries, **lm.kwargs)
        with pytest.raises(ReplayMissError) as info:
            call(lm, "x", logprobs=True, extra_body={"prompt_format": "completion"})
        requests.append(info.value.request)
    assert "top_logprobs" not in requests[0]
    assert request_key(requests[0]) == request_key(requests[1])


def test_make_lm_returns_a_dspy_lm():
    lm = make_lm("openai/gpt-4o-mini", api_key="sk-test")
    assert isinstance(lm, dspy.LM) and isinstance(lm, BackboneLM)


# --- refused parameters ---------------------------------------------------------------------------------------

@pytest.mark.parametrize(("model", "refused"), [
    ("anthropic/claude-3-5-haiku-20241022", {"logprobs", "seed"}),
    ("ollama_chat/llama3", {"logprobs"}),
])
def test_provider_refusal_is_retried_once_without_the_parameters(tmp_path, model, refused):
    """litellm refuses before any I/O; the retry reaches the (mocked) provider without them."""
    configure_cache("live", tmp_path)
    lm = make_lm(model, api_key="sk-test")
    with pytest.warns(RuntimeWarning, match="no token log-probs"):
        out = call(lm, logprobs=True, mock_response="You open it.")
    assert out == ["You open it."]
    assert refused_params(lm) == refused and not logprobs_available(lm)
    assert field_confidence(None, out[0]).source == "unavailable"  # the caller falls back to agreement
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # announced once per model
        call(lm, "again", logprobs=True, mock_response="ok")
    sent = lm.history[-1]["kwargs"]
    assert "logprobs" not in sent and "top_logprobs" not in sent
    assert len(lm.history) == 2, "later calls send no refused parameter, so they need no retry"


def test_openai_compatible_400_naming_logprobs_is_retried_without_them(tmp_path):
    fake = install_fake_provider()
    fake.fail_with(litellm.BadRequestError("logprobs is not supported by this server", model="m",
                                           llm_provider="openai"), times=1)
    configure_cache("live", tmp_path)
    lm = make_lm("fake/model")
    with pytest.warns(RuntimeWarning, match="no token log-probs"):
        out = call(lm, logprobs=True)
    assert out == ["You open the fridge 1."] and fake.calls == 2
    assert "logprobs" not in fake.last_params and fake.last_params["seed"] == 42
    assert not logprobs_available(lm)


def test_other_errors_are_not_retried(tmp_path):
    fake = install_fake_provider()
    fake.fail_with(litellm.BadRequestError("context length exceeded", model="m", llm_provider="openai"), times=5)
    configure_cache("live", tmp_path)
    lm = make_lm("fake/model")
    with pytest.raises(Exception, match="context length exceeded"):
        call(lm, logprobs=True)
    assert fake.calls == 1 and logprobs_available(lm)
    assert refusal_of(ValueError("anthropic does not support parameters: ['tools']")) is None


def test_a_recorded_refusal_replays_the_same_way(tmp_path):
    model = "anthropic/claude-3-5-haiku-20241022"
    configure_cache("record", tmp_path)
    with pytest.warns(RuntimeWarning):
        recorded = call(make_lm(model, api_key="sk-test"), logprobs=True, mock_response="You open it.")
    backbone._refused.clear()  # a new process knows nothing of the refusal
    configure_cache("replay", tmp_path)
    lm = make_lm(model, api_key="sk-test")
    replayed = call(lm, logprobs=True, mock_response="You open it.")
    assert replayed == recorded and refused_params(lm) == {"logprobs", "seed"}


def test_refusals_are_kept_per_endpoint():
    a = make_lm("openai/m", api_base="http://a:1/v1", api_key="k")
    b = make_lm("openai/m", api_base="http://b:1/v1", api_key="k")
    backbone._mark(a, frozenset({"seed"}))
    assert refused_params(a) == {"seed"} and refused_params(b) == frozenset()


# --- response shapes and sentinels ----------------------------------------------------------------------------

@pytest.mark.parametrize(("shape", "mean", "dropped"), [
    (CHAT, -0.25, 0),
    (LEGACY, -0.25, 0),
    (VLLM, (-0.1 - 0.2 - 0.4) / 3, 1),
])
def test_each_logprob_shape_through_litellm(tmp_path, shape, mean, dropped):
    configure_cache("live", tmp_path)
    lm = make_lm("hosted_vllm/m", api_base="http://127.0.0.1:9/v1")
    out = call(lm, logprobs=True, mock_response=mock(shape))
    conf = field_confidence(out[0]["logprobs"], out[0]["text"])
    assert conf.source == "logprobs"
    assert conf.mean_logprob == pytest.approx(mean) and conf.n_dropped == dropped
    assert conf.n_tokens == 4 - dropped


def test_sentinels_are_dropped_and_counted():
    tokens = [TokenLogprob("a", -0.5, 0), TokenLogprob("b", -9999.0, 1), TokenLogprob("c", -math.inf, 2),
              TokenLogprob("d", math.nan, 3), TokenLogprob("e", -99.0, 4)]
    conf = span_confidence(tokens, (0, 5))
    assert conf.n_tokens == 2 and conf.n_dropped == 3 and conf.mean_logprob == pytest.approx((-0.5 - 99.0) / 2)
    only = span_confidence([TokenLogprob("x", -9999.0, 0)], (0, 1))
    assert only.q is None and only.source == "unavailable" and only.n_dropped == 1


def test_split_utf8_tokens_are_rebuilt_from_bytes():
    """OpenAI may split a character over tokens and show byte escapes as their text."""
    e_acute = "é".encode()
    raw = {"content": [{"token": "caf", "logprob": -0.1, "bytes": list(b"caf")},
                       {"token": "bytes:\\xc3", "logprob": -0.2, "bytes": [e_acute[0]]},
                       {"token": "bytes:\\xa9", "logprob": -0.3, "bytes": [e_acute[1]]},
                       {"token": " au lait", "logprob": -0.4, "bytes": list(b" au lait")}]}
    tokens = normalize_logprobs(raw)
    assert "".join(t.token for t in tokens) == "café au lait"
    assert [t.offset for t in tokens] == [0, 3, 3, 4]
    assert field_confidence(raw, "au lait").mean_logprob == pytest.approx(-0.4)


def test_async_calls_retry_a_refusal_too(tmp_path):
    import asyncio

    configure_cache("live", tmp_path)
    lm = make_lm("ollama_chat/llama3")
    with pytest.warns(RuntimeWarning, match="no token log-probs"):
        out = asyncio.run(lm.acall(messages=[{"role": "user", "content": "hi"}], logprobs=True, mock_response="ok"))
    assert out == ["ok"] and not logprobs_available(lm)


def test_a_predictor_asking_for_logprobs_gets_them_over_http(tmp_path):
    """The world models' path: dspy.Predict with config={"logprobs": True} on an OpenAI-compatible server."""
    configure_cache("live", tmp_path)
    lm = make_lm("openai/served-gemma", api_base="http://127.0.0.1:9/v1", api_key="none")
    completion = "[[ ## answer ## ]]\nYou open it.\n\n[[ ## completed ## ]]"
    pieces = ["[[ ## answer ## ]]\n", "You", " open", " it", ".", "\n\n[[ ## completed ## ]]"]
    logprobs = {"content": [{"token": t, "logprob": -0.5 if "##" in t else -0.1, "bytes": list(t.encode()),
                             "top_logprobs": []} for t in pieces]}
    with dspy.context(lm=lm, adapter=dspy.ChatAdapter()):
        pred = dspy.Predict("question -> answer")(
            question="open it?", config={"logprobs": True, "mock_response": mock(logprobs, text=completion)})
    assert lm.history[-1]["kwargs"]["top_logprobs"] == 1
    conf = field_confidence(pred.get("logprobs"), pred.answer)
    assert pred.answer == TEXT and conf.source == "logprobs" and conf.mean_logprob == pytest.approx(-0.1)
