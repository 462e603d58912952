"""Confidence math: hand-computed values, scaffolding exclusion, provider shapes, the log-space gate."""

from __future__ import annotations

import math

import pytest

from worldevolver.lm.confidence import (
    Confidence,
    agreement_confidence,
    field_confidence,
    normalize_logprobs,
    span_confidence,
)

# A ChatAdapter-style completion: field markers around the prediction text.
TOKENS = [
    ("[[ ## next_observation ## ]]", -0.01),
    ("\n", -0.02),
    ("You", -0.5),
    (" open", -0.25),
    (" the", -0.1),
    (" fridge", -1.0),
    ("\n\n", -0.03),
    ("[[ ## completed ## ]]", -0.04),
]


def openai_shape(pairs):
    return {"content": [{"token": t, "logprob": lp, "top_logprobs": []} for t, lp in pairs]}


def test_mean_over_prediction_tokens_only():
    conf = field_confidence(openai_shape(TOKENS), "You open the fridge", marker="[[ ## next_observation ## ]]")
    expected = (-0.5 - 0.25 - 0.1 - 1.0) / 4
    assert conf.n_tokens == 4
    assert conf.mean_logprob == pytest.approx(expected, abs=1e-15)
    assert conf.q == pytest.approx(math.exp(expected), abs=1e-15)
    assert conf.source == "logprobs"


def test_json_scaffolding_excluded():
    pairs = [('{"', -0.3), ("next_observation", -0.2), ('":', -0.1), (' "', -0.1), ("Nothing", -0.7),
             (" happens", -0.1), (".", -0.2), ('"}', -0.05)]
    conf = field_confidence(openai_shape(pairs), "Nothing happens.", marker='"next_observation":')
    assert conf.n_tokens == 3
    assert conf.mean_logprob == pytest.approx((-0.7 - 0.1 - 0.2) / 3)


def test_legacy_completion_shape_uses_text_offsets():
    raw = {"tokens": [" You", " see", " a", " mug"], "token_logprobs": [-1.0, -0.5, -0.25, -0.25],
           "text_offset": [100, 104, 108, 110]}
    tokens = normalize_logprobs(raw)
    assert [t.offset for t in tokens] == [0, 4, 8, 10]
    conf = span_confidence(tokens)
    assert conf.mean_logprob == pytest.approx(-0.5)


def test_pair_list_and_object_shapes_agree():
    class Tok:
        def __init__(self, token, logprob):
            self.token, self.logprob = token, logprob

    class Choice:
        content = [Tok("a", -0.1), Tok("b", -0.3)]

    assert normalize_logprobs(Choice()) == normalize_logprobs([("a", -0.1), ("b", -0.3)])


def test_missing_logprobs_is_unavailable_not_one():
    conf = field_confidence(None, "anything")
    assert conf.q is None and conf.source == "unavailable"
    assert not conf.passes(0.5)
    assert conf.passes(None)


def test_value_not_found_is_unavailable():
    assert field_confidence(openai_shape(TOKENS), "a sentence the model never wrote").q is None


def test_gate_compares_in_log_space_near_one():
    tau = 1 - 1e-6
    just_above = Confidence(q=math.exp(math.log(tau) + 1e-12), mean_logprob=math.log(tau) + 1e-12,
                            n_tokens=3, source="logprobs")
    just_below = Confidence(q=math.exp(math.log(tau) - 1e-12), mean_logprob=math.log(tau) - 1e-12,
                            n_tokens=3, source="logprobs")
    assert just_above.passes(tau)
    assert not just_below.passes(tau)


def test_agreement_estimator():
    conf = agreement_confidence("you see a mug", ["you see a mug", "you see a cup"])
    assert conf.source == "agreement"
    assert conf.q == pytest.approx((1.0 + 0.75) / 2)
    assert agreement_confidence("x", []).q is None
