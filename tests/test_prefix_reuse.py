"""Prefix reuse across calls: the reused prompt tokens reported per call, counted in ``Usage`` and
summed into the prediction summary's ``cost.reused_prompt_share``; (live) the embedded engine keeps
its KV cache across consecutive calls with either decoder."""

from __future__ import annotations

import pytest

from worldevolver.evals.runs.records import TransitionRecord
from worldevolver.evals.scoring.summary import summarize
from worldevolver.lm.usage import Usage, usage_from_entries
from worldevolver.programs.base import Foresight, UpdateReport

RUN = {"config": {}, "method": "worldevolver", "model": "local/gemma-3-270m", "env": "alfworld", "preset": "fast"}


def test_usage_reads_the_cached_prompt_tokens_a_provider_reports():
    usage = usage_from_entries({"local/gemma-3-270m": [
        {"prompt_tokens": 100, "completion_tokens": 5, "prompt_tokens_details": {"cached_tokens": 60}},
        {"prompt_tokens": 50, "completion_tokens": 5, "prompt_tokens_details": None},
        {"prompt_tokens": 10, "completion_tokens": 1, "prompt_tokens_details": {"cached_tokens": 99}},
    ]})
    assert usage.prompt_tokens == 160
    assert usage.cached_prompt_tokens == 60 + 0 + 10  # never more than the call's prompt
    assert (Usage(cached_prompt_tokens=2) + Usage(cached_prompt_tokens=3)).cached_prompt_tokens == 5


def _record(i: int, prompt: int, cached: int, update_prompt: int = 0, update_cached: int = 0) -> TransitionRecord:
    usage = Usage(llm_calls=1, prompt_tokens=prompt, cached_prompt_tokens=cached)
    return TransitionRecord(index=i, trajectory_id="t", step=i, action="a", next_observation="p",
                            foresight=Foresight(method="m", prediction="p", usage=usage), exact_match=True,
                            token_f1=1.0, update=UpdateReport(usage=Usage(llm_calls=1, prompt_tokens=update_prompt,
                                                                          cached_prompt_tokens=update_cached)))


def test_the_summary_reports_the_reused_share_of_prompt_tokens():
    cost = summarize([_record(0, 100, 0), _record(1, 100, 80, 50, 20)], run=RUN).cost
    assert cost.reused_prompt_share == pytest.approx(100 / 250)
    assert summarize([], run=RUN).cost.reused_prompt_share is None
    assert "reused_prompt_share" in cost.model_dump()


def test_a_summary_written_before_the_share_was_kept_dumps_without_it():
    from worldevolver.evals.scoring.summary import PredictCost

    old = {"seconds_per_transition": 1.0, "predict_seconds_per_transition": 1.0, "total_seconds": 2,
           "llm_calls_per_transition": 1.0, "predict_llm_calls_per_transition": 1.0,
           "prompt_tokens_per_transition": 10.0, "completion_tokens_per_transition": 1.0,
           "peak_prompt_tokens_per_call": 10, "retrieval_ms_per_call": None}
    assert "reused_prompt_share" not in PredictCost(**old).model_dump()


def test_the_local_provider_reports_the_reused_prefix():
    from worldevolver.lm.llama_engine import Generation
    from worldevolver.lm.local import _build_response

    gen = Generation(text="ok", tokens=["ok"], logprobs=[-0.1], prompt_tokens=40, cached_prompt_tokens=25,
                     finish_reason="stop", seconds=0.1)
    usage = _build_response(gen, "local/gemma-3-270m", want_logprobs=False).usage
    assert usage.prompt_tokens_details.cached_tokens == 25


@pytest.mark.live
@pytest.mark.parametrize("decoder", ["plain", "lookup"])
def test_the_engine_keeps_the_kv_cache_across_calls(decoder):
    from worldevolver.lm.llama_engine import LocalEngine

    engine = LocalEngine("gemma-3-270m", decoder=decoder, flash_attn=True)
    stable = "You are a world model for a text game. Rules: doors stay open once opened.\n\n" * 4
    first = engine.generate(stable + "State: a hall.\nAction: look\nNext state:", max_tokens=8, stop=["\n"])
    second = engine.generate(stable + "State: a kitchen.\nAction: open fridge\nNext state:", max_tokens=8, stop=["\n"])
    again = engine.generate(stable + "State: a kitchen.\nAction: open fridge\nNext state:", max_tokens=8, stop=["\n"])
    third = engine.generate(stable + "State: a kitchen.\nAction: open fridge\nNext state:", max_tokens=8, stop=["\n"])
    assert first.cached_prompt_tokens == 0
    shared = len(engine.llm.tokenize(stable.encode(), add_bos=True, special=True))
    assert shared - 2 <= second.cached_prompt_tokens < second.prompt_tokens
    assert again.cached_prompt_tokens == again.prompt_tokens - 1  # the last token is evaluated again
    # The same cache state evaluates in the same batch shapes, hence the same kernels: equal on any CPU.
    assert (third.text, third.tokens, third.logprobs) == (again.text, again.tokens, again.logprobs)
    # Another cache state evaluates the prompt's last token alone instead of as row 10 of a batch, which
    # other kernels may sum differently. Measured (AMD EPYC, AVX-512, flash attention, both decoders): no
    # difference with repacked weights (a 10-row batch's last row takes the one-row kernel); without them
    # (WORLDEVOLVER_LLAMA_EXTRA_BUFTS=0, as on AMX CPUs) |Δ log-prob| 0.059 on the first token, 0.046 on
    # the second; the first token's top-2 logit margin is 0.78-0.97. So only the first token is compared,
    # within 0.1: it fails if a CPU's kernels drift more than that across batch shapes.
    assert again.tokens[0] == second.tokens[0]
    assert abs(again.logprobs[0] - second.logprobs[0]) <= 0.1
    assert engine.prompt_tokens_reused == (second.cached_prompt_tokens + again.cached_prompt_tokens
                                           + third.cached_prompt_tokens)


@pytest.mark.live
def test_forget_prefix_makes_the_next_prompt_decode_as_in_a_fresh_engine():
    """After ``forget_prefix`` a prompt is evaluated whole: the same tokens and log-probs as in an engine that never
    saw another prompt, so a run's records do not depend on the run before it in the process."""
    from worldevolver.lm.llama_engine import LocalEngine

    prompt = "You are a world model for a text game.\n\nState: a kitchen.\nAction: open fridge\nNext state:"
    fresh = LocalEngine("gemma-3-270m").generate(prompt, max_tokens=8, stop=["\n"])
    engine = LocalEngine("gemma-3-270m")
    engine.generate("You are a world model for a text game.\n\nState: a hall.\nAction: look\nNext state:",
                    max_tokens=8, stop=["\n"])
    engine.forget_prefix()
    after = engine.generate(prompt, max_tokens=8, stop=["\n"])
    assert after.cached_prompt_tokens == 0
    assert (after.text, after.tokens, after.logprobs) == (fresh.text, fresh.tokens, fresh.logprobs)
    LocalEngine("gemma-3-270m").forget_prefix()  # an engine that never loaded its model: nothing to forget
