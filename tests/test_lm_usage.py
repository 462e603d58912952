"""One Usage value measured through DSPy's usage tracking: replay, threads, nesting, cost."""

from __future__ import annotations

import threading
import warnings

import dspy
import pytest
from fake_provider import install_fake_provider

from worldevolver.lm import Usage, configure_cache, make_lm, measure_usage
from worldevolver.lm.calls import complete
from worldevolver.lm.usage import price_usd


def words(n: int) -> str:
    return " ".join(f"w{i}" for i in range(n))


def reply_by_prompt(messages: list[dict]) -> str:
    """Reply with as many words as the last message's first token says (so each caller is distinct)."""
    return words(int(str(messages[-1]["content"]).split()[0]))


@pytest.fixture
def fake():
    return install_fake_provider(reply=reply_by_prompt)


def ask(lm, n: int, suffix: str = ""):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return lm(messages=[{"role": "user", "content": f"{n} words please{suffix}"}])


def test_usage_adds_up_and_unknown_cost_is_contagious():
    a = Usage(llm_calls=1, prompt_tokens=10, completion_tokens=2, latency_s=0.5, cost_usd=0.25)
    b = Usage(llm_calls=2, prompt_tokens=5, completion_tokens=1, latency_s=1.0, cost_usd=0.5)
    assert a + b == Usage(llm_calls=3, prompt_tokens=15, completion_tokens=3, latency_s=1.5, cost_usd=0.75)
    assert sum([a, b]) == a + b and Usage() + a == a
    assert (a + Usage(cost_usd=None)).cost_usd is None
    assert (a + b).total_tokens == 18


def test_usage_under_replay_equals_usage_under_record(tmp_path, fake):
    predictor = dspy.Predict("question -> answer")
    lm = make_lm("fake/model")

    def run():
        with measure_usage() as meter, dspy.context(lm=lm, adapter=dspy.ChatAdapter()):
            fake.reply = "[[ ## answer ## ]]\nYou open the fridge 1.\n\n[[ ## completed ## ]]"
            pred = predictor(question="open fridge 1?")
        return pred, meter.usage

    configure_cache("record", tmp_path)
    recorded, recorded_usage = run()
    configure_cache("replay", tmp_path)
    replayed, replayed_usage = run()
    assert fake.calls == 1, "replay must not call the provider"
    assert replayed.answer == recorded.answer
    assert recorded_usage.llm_calls == 1 and recorded_usage.prompt_tokens == 7
    assert replayed_usage.model_dump(exclude={"latency_s"}) == recorded_usage.model_dump(exclude={"latency_s"})


def test_complete_reports_usage_identically_under_replay(tmp_path, fake):
    configure_cache("record", tmp_path)
    recorded = complete(make_lm("fake/model"), "3 words")
    configure_cache("replay", tmp_path)
    replayed = complete(make_lm("fake/model"), "3 words")
    assert recorded.usage.llm_calls == replayed.usage.llm_calls == 1
    assert (replayed.usage.prompt_tokens, replayed.usage.completion_tokens) == (
        recorded.usage.prompt_tokens, recorded.usage.completion_tokens) == (7, 3)
    assert replayed.usage.latency_s > 0


def test_threads_measure_only_their_own_calls(tmp_path, fake):
    configure_cache("live", tmp_path)
    lm = make_lm("fake/model")  # one LM shared by both threads, as agent and world model share one
    barrier = threading.Barrier(2)
    results: dict[int, Usage] = {}

    def worker(n: int) -> None:
        with measure_usage() as meter:
            barrier.wait()
            for i in range(5):
                ask(lm, n, suffix=f" {i}")
        results[n] = meter.usage

    threads = [threading.Thread(target=worker, args=(n,)) for n in (2, 9)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results[2].llm_calls == results[9].llm_calls == 5
    assert results[2].completion_tokens == 5 * 2 and results[9].completion_tokens == 5 * 9


def test_dspy_parallel_workers_count_in_the_enclosing_meter(tmp_path, fake):
    configure_cache("live", tmp_path)
    lm = make_lm("fake/model")
    with measure_usage() as meter:
        dspy.Parallel(num_threads=3, disable_progress_bar=True)([(lambda n: ask(lm, n), (n,)) for n in (1, 2, 3, 4)])
    assert meter.usage.llm_calls == 4 and meter.usage.completion_tokens == 1 + 2 + 3 + 4


def test_meters_nest(tmp_path, fake):
    configure_cache("live", tmp_path)
    lm = make_lm("fake/model")
    with measure_usage() as outer:
        ask(lm, 2)
        with measure_usage() as inner:
            ask(lm, 3)
            assert outer.usage.completion_tokens == 5, "the outer meter sees inner calls at once"
        ask(lm, 4)
    assert inner.usage.llm_calls == 1 and inner.usage.completion_tokens == 3
    assert outer.usage.llm_calls == 3 and outer.usage.completion_tokens == 9
    assert outer.usage.latency_s >= inner.usage.latency_s
    with dspy.track_usage() as tracker, measure_usage():  # a DSPy tracker outside still sees the calls
        ask(lm, 2)
    assert tracker.get_total_tokens()["fake/model"]["completion_tokens"] == 2


def test_cost_known_openai_model_from_a_mock_response(tmp_path):
    configure_cache("live", tmp_path)
    lm = make_lm("openai/gpt-4o-mini", api_key="sk-test")
    mock = {"choices": [{"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": "ok"}}],
            "model": "gpt-4o-mini", "usage": {"prompt_tokens": 1000, "completion_tokens": 100, "total_tokens": 1100}}
    with measure_usage() as meter:
        lm(messages=[{"role": "user", "content": "hi"}], mock_response=mock)
    usage = meter.usage
    assert (usage.llm_calls, usage.prompt_tokens, usage.completion_tokens) == (1, 1000, 100)
    import litellm

    prompt_cost, completion_cost = litellm.cost_per_token(model="openai/gpt-4o-mini", prompt_tokens=1000,
                                                          completion_tokens=100)
    assert usage.cost_usd == pytest.approx(prompt_cost + completion_cost) and usage.cost_usd > 0
    assert usage.cost_usd == pytest.approx(lm.history[-1]["cost"])  # litellm's own figure for the call


def test_cost_zero_for_local_and_none_for_unknown(tmp_path, fake):
    assert price_usd("local/gemma-3-270m", 500, 50) == 0.0
    assert price_usd("hosted_vllm/some/unpriced-model", 500, 50) is None
    configure_cache("live", tmp_path)
    with measure_usage() as meter:
        ask(make_lm("fake/model"), 2)  # a custom provider litellm has no price for
    assert meter.usage.llm_calls == 1 and meter.usage.cost_usd is None


@pytest.mark.live
def test_local_model_usage_costs_nothing_and_replays_identically(tmp_path):
    def run():
        with measure_usage() as meter:
            out = complete(make_lm("local/gemma-3-270m", max_tokens=6), "1, 2, 3,", completion_form=True)
        return out, meter.usage

    configure_cache("record", tmp_path)
    recorded, recorded_usage = run()
    configure_cache("replay", tmp_path)
    replayed, replayed_usage = run()
    assert recorded_usage.cost_usd == 0.0 and recorded_usage.llm_calls == 1 and recorded_usage.completion_tokens > 0
    assert replayed.text == recorded.text and replayed.confidence == recorded.confidence
    assert replayed_usage.model_dump(exclude={"latency_s"}) == recorded_usage.model_dump(exclude={"latency_s"})
    assert recorded.usage.model_dump(exclude={"latency_s"}) == recorded_usage.model_dump(exclude={"latency_s"})


def test_an_async_replay_counts_like_the_sync_recording(tmp_path, fake):
    import asyncio

    configure_cache("record", tmp_path)
    with measure_usage() as recorded:
        ask(make_lm("fake/model"), 3)

    async def replay():
        with measure_usage() as meter:
            await make_lm("fake/model").acall(messages=[{"role": "user", "content": "3 words please"}])
        return meter.usage

    configure_cache("replay", tmp_path)
    replayed = asyncio.run(replay())
    assert replayed.model_dump(exclude={"latency_s"}) == recorded.usage.model_dump(exclude={"latency_s"})
