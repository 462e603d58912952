"""The project against a real OpenAI-compatible server (llama-cpp-python's, on loopback).

The server serves the same packaged GGUF as the embedded ``local/gemma-3-270m`` (fixtures in
``tests/server_fixture.py``), so the in-process and HTTP paths can be compared token by token.
The commands are those of ``docs/serving.md`` with the model name swapped.

Measured here (one llama.cpp thread; 18 chat prompts, 9 of them system + user, and 10 completion
prompts, most of them ALFWorld observations and actions, 8 greedy tokens each, both sides starting
from the same KV-cache state): the same text every time; per-token log-probs within
3.5e-7 of each other (float32 log-softmax on the server, float64 in process) except the first token
of one 66-token system + user prompt, 6.5e-4 apart (the server evaluates the prompt with logits for
every position, which llama-cpp-python needs for log-probs, and the batch shape changes the
kernels); mean log-probs within 8.1e-5. On an AMD EPYC with AVX-512, no AMX and llama.cpp's
repacked weights (issue 30; the 4 cases of :func:`test_in_process_and_http_agree_token_by_token`):
the same text, per-token log-probs within 4.7e-7, means within 8.9e-8, ``ask``'s mean equal.
:data:`LOGPROB_TOLERANCE` is 2e-3, per token and on the mean (a 0.2% relative difference in q).

Both sides are first put in the same KV-cache state (:func:`same_cache_state`): one process
evaluates the same prompt differently when a cached prefix changes how it is split into batches
(up to 3.3e-2 on a first token's log-prob, in process alone).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from server_fixture import TOP_LOGPROBS_KEPT, _top_sorted, running_llama_server

pytestmark = pytest.mark.server

LOGPROB_TOLERANCE = 2e-3
MAX_TOKENS = 8  # few tokens: a base model rambles, and log-probs cost per generated token
ROOM = ("You are in the middle of a room. Looking quickly around you, you see a cabinet 1, a fridge 1, "
        "and a sinkbasin 1.")
ASK_PROMPT = f"{ROOM}\nAction: open fridge 1\nNext observation:"
CHAT_CASES = [
    [{"role": "user", "content": ASK_PROMPT}],
    [{"role": "system", "content": "You are the world model of a text game. Predict the next observation."},
     {"role": "user", "content": f"{ROOM}\nAction: go to cabinet 1"}],
]
COMPLETION_CASES = [f"{ROOM}\nAction: open fridge 1\nNext observation:", "The capital of France is"]
PAPER_MAX_TOKENS = 24  # server-side cap for the factorizer's 256 and the critic's 200 tokens
TIMING_KEYS = {"latency_s", "update_latency_s", "retrieval_ms"}
NO_KEY = {"OPENAI_API_KEY": "sk-no-key-needed"}  # openai/ wants a key; the loopback server ignores it


@pytest.fixture
def no_key(monkeypatch):
    for name, value in NO_KEY.items():
        monkeypatch.setenv(name, value)


def cli(argv: list[str]) -> int:
    """``worldevolver <argv>`` in this process."""
    from worldevolver.cli import main

    return main([str(a) for a in argv])


def same_cache_state(server) -> None:
    """Leave the embedded engine and the server with only BOS in their KV caches (a 1-token unrelated prompt)."""
    from worldevolver.lm.local import get_engine

    get_engine("gemma-3-270m").generate("Ok", max_tokens=1)
    server.post_json("/completions", {"model": server.model, "prompt": "Ok", "max_tokens": 1, "temperature": 0.0})


def ask_line(stderr: str) -> dict[str, str]:
    """The fields of ``ask``'s confidence line (``source``, ``mean_logprob``, ``seconds``, …)."""
    line = next((ln for ln in stderr.splitlines() if ln.startswith("confidence q=")), None)
    assert line is not None, f"no confidence line in ask's stderr:\n{stderr}"
    return dict(re.findall(r"(\w+)=([^\s,()]+)", line))


def transitions(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "transitions.jsonl").read_text().splitlines() if line.strip()]


def llm_calls(record: dict, part: str = "foresight") -> int:
    """LLM calls of a transition record's prediction (``foresight``) or memory update (``update``)."""
    return int(record[part]["usage"]["llm_calls"])


def without_timings(value):
    """A record with every wall-time field dropped, at any depth."""
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


def predict_argv(model: str, api_base: str, out: Path, cache_dir: Path, *extra: object, limit: int = 3) -> list:
    return ["predict", "--data", "alfworld-small", "--env", "alfworld", "--limit", limit, "--model", model,
            "--api-base", api_base, "--max-tokens", MAX_TOKENS, "--out", out, "--cache-dir", cache_dir,
            "--embedder", "none", "--no-progress", *extra]


def assert_logprob_confidence(records: list[dict]) -> None:
    sources = [r["foresight"]["confidence_source"] for r in records]
    assert sources == ["logprobs"] * len(records), (
        f"q must come from the server's log-probs, got sources {sources} (litellm returns log-probs only when "
        "the request carries top_logprobs as well as logprobs)")
    for r in records:
        assert 0.0 < r["foresight"]["confidence"] <= 1.0
        assert r["foresight"]["confidence"] == pytest.approx(math.exp(r["foresight"]["mean_logprob"]), rel=1e-9)


# ------------------------------------------------------------------ the two inference paths agree


def test_in_process_and_http_agree_token_by_token(llama_server):
    """Greedy text and per-token log-probs: the embedded engine vs the server, chat and completion form."""
    from worldevolver.lm.local import get_engine, render_completion, render_gemma_chat

    engine = get_engine("gemma-3-270m")
    for messages in CHAT_CASES:
        same_cache_state(llama_server)
        local = engine.generate(render_gemma_chat(messages), max_tokens=MAX_TOKENS, temperature=0.0, top_p=0.5,
                                seed=42, stop=["<end_of_turn>", "<start_of_turn>"])
        reply = llama_server.post_json("/chat/completions", {
            "model": llama_server.model, "messages": messages, "max_tokens": MAX_TOKENS, "temperature": 0.0,
            "top_p": 0.5, "seed": 42, "logprobs": True, "top_logprobs": 1})
        choice = reply["choices"][0]
        remote = [t["logprob"] for t in choice["logprobs"]["content"]]
        # the server renders the messages as the embedded provider does (system folded into the user turn)
        assert reply["usage"]["prompt_tokens"] == local.prompt_tokens
        assert choice["message"]["content"] == local.text
        _assert_close(local.logprobs, remote)
    for prompt in COMPLETION_CASES:
        same_cache_state(llama_server)
        local = engine.generate(render_completion([{"role": "user", "content": prompt}]), max_tokens=MAX_TOKENS,
                                temperature=0.0, top_p=0.5, seed=42)
        reply = llama_server.post_json("/completions", {
            "model": llama_server.model, "prompt": prompt, "max_tokens": MAX_TOKENS, "temperature": 0.0,
            "top_p": 0.5, "seed": 42, "logprobs": 1})
        choice = reply["choices"][0]
        assert reply["usage"]["prompt_tokens"] == local.prompt_tokens
        assert choice["text"] == local.text
        _assert_close(local.logprobs, choice["logprobs"]["token_logprobs"])


def _assert_close(local: list[float], remote: list[float]) -> None:
    assert len(local) == len(remote) > 0
    assert max(abs(a - b) for a, b in zip(local, remote, strict=True)) <= LOGPROB_TOLERANCE
    assert abs(sum(local) / len(local) - sum(remote) / len(remote)) <= LOGPROB_TOLERANCE


def test_ask_in_process_and_over_http_agree(llama_server, no_key, capsys, tmp_path):
    """``ask`` on ``local/gemma-3-270m`` and on the served model: same text, same mean log-prob, both from log-probs."""
    common = ["--form", "chat", "--max-tokens", MAX_TOKENS, "--cache-dir", tmp_path / "llm", ASK_PROMPT]
    same_cache_state(llama_server)
    assert cli(["ask", "--model", "local/gemma-3-270m", *common]) == 0
    local = capsys.readouterr()
    assert cli(["ask", "--model", llama_server.openai_model, "--api-base", llama_server.base_url, *common]) == 0
    remote = capsys.readouterr()
    local_fields, remote_fields = ask_line(local.err), ask_line(remote.err)
    assert local.out == remote.out
    assert local_fields["source"] == "logprobs"
    assert remote_fields["source"] == "logprobs", f"HTTP confidence came from {remote_fields['source']}"
    assert abs(float(local_fields["mean_logprob"]) - float(remote_fields["mean_logprob"])) <= LOGPROB_TOLERANCE


# ------------------------------------------------------------------ the CLI over HTTP


def test_ask_over_http_is_quick_and_uses_logprobs(llama_server, tmp_path):
    """The console script, as a user runs it: a few seconds, one request, q from log-probs."""
    exe = Path(sys.executable).with_name("worldevolver")
    command = [str(exe)] if exe.exists() else [sys.executable, "-m", "worldevolver.cli"]
    before = llama_server.n_requests("/v1/chat/completions")
    start = time.perf_counter()
    done = subprocess.run([*command, "ask", "--model", llama_server.openai_model, "--api-base", llama_server.base_url,
                           "--max-tokens", str(MAX_TOKENS), "--cache-dir", str(tmp_path / "llm"), ASK_PROMPT],
                          capture_output=True, text=True, timeout=120, env={**os.environ, **NO_KEY})
    wall = time.perf_counter() - start
    assert done.returncode == 0, done.stderr
    fields = ask_line(done.stderr)
    assert done.stdout.strip()
    assert float(fields["seconds"]) < 15.0, f"ask took {fields['seconds']} s in the LM call ({wall:.1f} s in all)"
    assert fields["source"] == "logprobs", f"confidence source {fields['source']}, not logprobs"
    assert llama_server.n_requests("/v1/chat/completions") - before == 1


@pytest.mark.parametrize(("provider", "layout"), [("openai", "paper"), ("hosted_vllm", "completion")])
def test_predict_zero_shot_over_http(llama_server, no_key, tmp_path, provider, layout):
    """``predict`` on 3 transitions through ``--api-base``: one request per transition (the completion layout's on
    ``/v1/completions``), q from log-probs."""
    model = f"{provider}/{llama_server.model}"
    route = "/v1/completions" if layout == "completion" else "/v1/chat/completions"  # a completion prompt as it is
    before = llama_server.n_requests(route)
    argv = predict_argv(model, llama_server.base_url, tmp_path / "run", tmp_path / "llm",
                        "--method", "zero-shot", "--layout", layout)
    assert cli(argv) == 0
    records = transitions(tmp_path / "run")
    assert len(records) == 3
    assert [r["foresight"]["failed"] for r in records] == [False] * 3, [r["foresight"]["failure"] for r in records]
    requests = llama_server.n_requests(route) - before
    assert requests == sum(llm_calls(r) for r in records), "llm_calls must count the requests the server saw"
    assert_logprob_confidence(records)
    assert requests == 3
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["preset"] == summary["config"]["preset"] == "paper", "preset auto is paper over HTTP"
    assert summary["cost"]["cost_usd"] is None, "a self-hosted model has no price: the cost is unknown, not 0"


# ------------------------------------------------------------------ the paper preset, recorded and replayed


def test_paper_preset_records_then_replays_with_the_server_stopped(tmp_path, no_key):
    """WorldEvolver, paper preset (LLM factorizer and critic), 2 transitions: record, stop the server, replay.

    The base model's factorizer replies are no triples, so both sides factorize to the empty set and the
    critic has no mismatch to run on here; :func:`test_paper_critic_over_http` drives it directly."""
    store = tmp_path / "llm"
    with running_llama_server(tmp_path / "logs", max_tokens_cap=PAPER_MAX_TOKENS) as server:
        recorded_argv = predict_argv(server.openai_model, server.base_url, tmp_path / "recorded", store,
                                     "--method", "worldevolver", "--preset", "paper", "--cache-mode", "record",
                                     limit=2)
        assert cli(recorded_argv) == 0
        requests = server.n_requests("/v1/chat/completions")
    assert not server.running
    recorded = transitions(tmp_path / "recorded")
    assert len(recorded) == 2
    assert [r["foresight"]["failed"] for r in recorded] == [False, False], [r["foresight"]["failure"] for r in recorded]
    assert sum(llm_calls(r, "update") for r in recorded) >= 2, "the LLM factorizer must run over HTTP"
    assert requests == sum(llm_calls(r) + llm_calls(r, "update") for r in recorded)

    replay_argv = predict_argv(server.openai_model, server.base_url, tmp_path / "replayed", store,
                               "--method", "worldevolver", "--preset", "paper", "--cache-mode", "replay", limit=2)
    assert cli(replay_argv) == 0
    replayed = transitions(tmp_path / "replayed")
    assert without_timings(replayed) == without_timings(recorded)
    assert [(r["foresight"]["prediction"], r["foresight"]["confidence"]) for r in replayed] == [
        (r["foresight"]["prediction"], r["foresight"]["confidence"]) for r in recorded]
    assert_logprob_confidence(recorded)


def test_paper_critic_over_http(llama_server, no_key):
    """The LLM rule critic on the served model: one request per mismatch batch; a bad reply is no crash."""
    from worldevolver.lm.factory import make_lm
    from worldevolver.memory.semantic import Mismatch, SemanticMemory
    from worldevolver.programs.memory_programs import RuleCritic

    lm = make_lm(llama_server.openai_model, api_base=llama_server.base_url)
    memory = SemanticMemory(critic=RuleCritic(lm, max_tokens=32), env="ALFWorld", k_ms=1)
    before = llama_server.n_requests("/v1/chat/completions")
    outcome = memory.add_mismatch(Mismatch(state=ROOM, action="open fridge 1", prediction="Nothing happens.",
                                           gold_next="You open the fridge 1. The fridge 1 is open. In it, you see "
                                                     "an apple 1."))
    assert outcome.ran
    assert memory.n_critic_calls == 1
    assert outcome.created or outcome.error
    assert llama_server.n_requests("/v1/chat/completions") - before == 1


def test_fixture_top_log_prob_selection_is_sorted_head():
    """The fixture's numpy stand-in for llama-cpp-python's vocabulary sort returns the same head (ties included)."""
    import numpy as np

    values = np.random.default_rng(0).standard_normal(5000).astype(np.float32)
    values[[3, 70, 4000]] = values.max()
    for row in (values, values.tolist()):
        expected = sorted(zip(row, range(len(row)), strict=True), reverse=True)[:TOP_LOGPROBS_KEPT]
        assert _top_sorted(zip(row, range(len(row)), strict=False), reverse=True) == expected
    assert _top_sorted([3, 1, 2], reverse=True) == [3, 2, 1]


# ------------------------------------------------------------------ embeddings


@pytest.mark.parametrize("provider", ["openai", "hosted_vllm"])
def test_embeddings_over_http(llama_embedding_server, no_key, provider):
    """The litellm embedder against ``/v1/embeddings``: one unit vector per text, deterministic."""
    from worldevolver.memory.embeddings import LiteLLMEmbedder

    embedder = LiteLLMEmbedder(f"{provider}/{llama_embedding_server.model}", api_base=llama_embedding_server.base_url)
    texts = ["You open the fridge 1.", "The fridge 1 is open.", "You open the fridge 1."]
    vectors = embedder.embed(texts)
    assert vectors.shape == (3, 640)
    norms = (vectors * vectors).sum(axis=1)
    assert norms.tolist() == pytest.approx([1.0, 1.0, 1.0], abs=1e-5)
    assert float(vectors[0] @ vectors[2]) == pytest.approx(1.0, abs=1e-5)
    assert float(vectors[0] @ vectors[1]) < 0.999


@pytest.fixture
def private_embedding_cache(monkeypatch, tmp_path):
    """Embedding vectors cached under this test's folder, not in the user's cache."""
    from worldevolver.lm import factory

    monkeypatch.setattr(factory, "DEFAULT_CACHE_DIR", tmp_path / "cache" / "llm")
    return tmp_path / "cache" / "embeddings"


def test_predict_rawm_phi_with_the_http_embedder(llama_embedding_server, no_key, private_embedding_cache, tmp_path):
    """``predict --method rawm-phi --embedder openai/<served> --embedder-api-base URL``: RAWM-φ's library and
    the cosine metric are embedded by the server (the backbone is the embedded model)."""
    from worldevolver.memory.embeddings import LiteLLMEmbedder

    server = llama_embedding_server
    data = Path(__file__).parent / "fixtures" / "alfworld_small.json"  # 23 transitions: the library, one request
    out = tmp_path / "run"
    before = server.n_requests("/v1/embeddings")
    argv = ["predict", "--data", data, "--env", "alfworld", "--limit", 3, "--method", "rawm-phi",
            "--max-tokens", MAX_TOKENS, "--embedder", server.openai_model, "--embedder-api-base", server.base_url,
            "--out", out, "--cache-dir", tmp_path / "llm", "--no-progress"]
    assert cli(argv) == 0
    records = transitions(out)
    assert len(records) == 3 and [r["foresight"]["failed"] for r in records] == [False] * 3
    assert all(len(r["foresight"]["grounding"]["retrieved"]) == 1 for r in records), \
        "top-1 from the server-embedded library"
    # the library (23 keys, one batch; the queries are keys of it, served from the cache), then the cosine's
    assert server.n_requests("/v1/embeddings") - before >= 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["embedder"] == server.openai_model
    assert summary["config"]["embedder_api_base"] == server.base_url
    direct = LiteLLMEmbedder(server.openai_model, api_base=server.base_url)
    predictions = direct.embed([r["foresight"]["prediction"] for r in records])
    golds = direct.embed([r["next_observation"] for r in records])
    expected = sum(float(p @ g) for p, g in zip(predictions, golds, strict=True)) / 3
    assert -1.0 <= summary["cosine_similarity"] <= 1.0
    assert summary["cosine_similarity"] == pytest.approx(expected, abs=1e-5)
    assert (private_embedding_cache / "embeddings.sqlite").exists()


def test_plan_rawm_phi_library_with_the_http_embedder(llama_embedding_server, no_key, private_embedding_cache):
    """``plan --world-model rawm-phi --embedder ... --embedder-api-base ...`` embeds its library on the server."""
    from worldevolver.evals.assembly.build import assemble
    from worldevolver.evals.plan.config import PlanConfig

    server = llama_embedding_server
    before = server.n_requests("/v1/embeddings")
    config = PlanConfig(env="alfworld", agent="react", world_model="rawm-phi", out=str(private_embedding_cache.parent),
                        rawm_data=str(Path(__file__).parent / "fixtures" / "alfworld_small.json"),
                        embedder=server.hosted_vllm_model, embedder_api_base=server.base_url, progress=False)
    world_model = assemble(config.run_spec()).world_model
    assert world_model is not None and server.n_requests("/v1/embeddings") - before == 1
    assert config.preset == "fast"  # auto on the embedded backbone
