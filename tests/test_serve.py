"""``worldevolver serve`` and the completion layout over HTTP, against the real llama.cpp server on loopback.

Measured here (12 completion prompts: the 2 of ``tests/test_server_http.py`` and the completion
layout's prompts of the first 10 ALFWorld transitions, 8 greedy tokens each, both sides from the
same KV-cache state), in-process ``local/gemma-3-270m`` vs the served model through
``/v1/completions``: the same text 12 of 12 times, the same prompt token counts, per-token log-probs
within 4.7e-7 of each other and mean log-probs within 5.7e-8. :data:`COMPLETION_LOGPROB_TOLERANCE`
is 1e-5 (20 times the worst difference seen). Before completion prompts went to
``/v1/completions``, they were wrapped in the chat template, and no text matched.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import litellm
import pytest
from server_fixture import running_llama_server
from test_server_http import COMPLETION_CASES, NO_KEY, cli, same_cache_state, transitions

from worldevolver.lm import configure_cache, make_lm
from worldevolver.lm.calls import complete
from worldevolver.lm.confidence import normalize_logprobs

pytestmark = pytest.mark.server

COMPLETION_LOGPROB_TOLERANCE = 1e-5
MAX_TOKENS = 8
DOCS = Path(__file__).resolve().parents[1] / "docs" / "serving.md"


@pytest.fixture
def no_key(monkeypatch):
    for name, value in NO_KEY.items():
        monkeypatch.setenv(name, value)


def layout_prompts(n: int = 3) -> list[str]:
    """The completion layout's prompts of the first ``n`` ALFWorld transitions."""
    from worldevolver.evals.datasets.names import resolve_data
    from worldevolver.evals.datasets.word2world import load_word2world
    from worldevolver.signatures.adapters import render_completion_prompt

    steps = list(load_word2world(resolve_data("alfworld-small")).steps())[:n]
    return [render_completion_prompt({"env_name": "ALFWorld", "task_goal": s.goal, "observation": s.observation,
                                      "action": s.action}) for s in steps]


def test_completion_prompts_in_process_and_over_http_agree(llama_server, no_key, tmp_path):
    """The completion-layout twin of the chat agreement test: the LM layer's call, in process and over HTTP."""
    configure_cache("live", tmp_path)
    local = make_lm("local/gemma-3-270m", max_tokens=MAX_TOKENS)
    remote = make_lm(llama_server.openai_model, api_base=llama_server.base_url, max_tokens=MAX_TOKENS)
    chat_before = llama_server.n_requests("/v1/chat/completions")
    text_before = llama_server.n_requests("/v1/completions")
    prompts = [*COMPLETION_CASES, *layout_prompts()]
    for prompt in prompts:
        same_cache_state(llama_server)
        a = complete(local, prompt, completion_form=True, stop=["\n\n"])
        b = complete(remote, prompt, completion_form=True, stop=["\n\n"])
        assert b.text == a.text and b.usage.prompt_tokens == a.usage.prompt_tokens
        ours, theirs = ([t.logprob for t in normalize_logprobs(c.raw_logprobs)] for c in (a, b))
        assert len(ours) == len(theirs) > 0 and b.confidence.source == "logprobs"
        assert max(abs(x - y) for x, y in zip(ours, theirs, strict=True)) <= COMPLETION_LOGPROB_TOLERANCE
        assert abs(a.confidence.mean_logprob - b.confidence.mean_logprob) <= COMPLETION_LOGPROB_TOLERANCE
    assert llama_server.n_requests("/v1/chat/completions") == chat_before, "no completion prompt in a chat template"
    # one warm-up (same_cache_state) and one call per prompt
    assert llama_server.n_requests("/v1/completions") - text_before == 2 * len(prompts)


def test_predict_completion_layout_over_http_matches_in_process(llama_server, no_key, tmp_path):
    """``predict --layout completion``: the same predictions from the served model as from the embedded one."""
    common = ["predict", "--data", "alfworld-small", "--env", "alfworld", "--limit", 3, "--method", "zero-shot",
              "--layout", "completion", "--preset", "fast", "--max-tokens", MAX_TOKENS, "--embedder", "none",
              "--no-progress", "--cache-dir", tmp_path / "llm"]
    assert cli([*common, "--out", tmp_path / "local"]) == 0
    before = llama_server.n_requests("/v1/completions")
    assert cli([*common, "--model", llama_server.hosted_vllm_model, "--api-base", llama_server.base_url,
                "--out", tmp_path / "http"]) == 0
    local, remote = transitions(tmp_path / "local"), transitions(tmp_path / "http")
    assert [r["foresight"]["prediction"] for r in remote] == [r["foresight"]["prediction"] for r in local]
    assert [r["foresight"]["failed"] for r in remote] == [False] * 3
    assert llama_server.n_requests("/v1/completions") - before == 3


def _generated_tokens(log: str) -> list[int]:
    """Tokens generated per request, from llama.cpp's timing lines (``eval time = … / N runs``)."""
    return [int(n) for n in re.findall(r"(?<!prompt) eval time =\s+[\d.]+ ms /\s+(\d+) runs", log)]


def test_the_server_stops_generating_when_the_client_gives_up(tmp_path, no_key):
    """A client timeout closes the connection; the server stops that generation instead of finishing it."""
    with running_llama_server(tmp_path / "logs") as server:
        with pytest.raises(litellm.Timeout):  # counting on: the base model does not stop before 400 tokens
            litellm.text_completion(model=f"text-completion-openai/{server.model}", api_base=server.base_url,
                                    prompt="1, 2, 3, 4, 5, 6, 7, 8,", max_tokens=400, temperature=0.0, logprobs=1,
                                    timeout=2.0, num_retries=0)
        reply = server.post_json("/completions", {"model": server.model, "prompt": "Ok", "max_tokens": 1})
        assert reply["choices"][0]["finish_reason"] in ("length", "stop")
        generated = _generated_tokens(server.log_path.read_text(errors="replace"))
    # llama.cpp counts decode runs (one fewer than the tokens): 399 when the request runs to its end; 11 measured
    # here when the client gave up after 2 s (about 10 tokens/s on a busy 2-core CPU)
    assert generated and max(generated) < 200, f"the abandoned request ran to {max(generated)} decode runs"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _console(bindir: Path) -> Path:
    """A ``worldevolver`` executable that runs this checkout's CLI (exec: signals reach the CLI itself)."""
    bindir.mkdir(parents=True, exist_ok=True)
    exe = bindir / "worldevolver"
    exe.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m worldevolver.cli "$@"\n')
    exe.chmod(0o755)
    return exe


def test_serve_prints_the_flags_and_stops_cleanly_on_sigterm(tmp_path):
    port = _free_port()
    out, err = tmp_path / "serve.out", tmp_path / "serve.err"  # files: the server's log could fill a pipe
    with out.open("w") as stdout, err.open("w") as stderr:
        process = subprocess.Popen([str(_console(tmp_path / "bin")), "serve", "--port", str(port)], stdout=stdout,
                                   stderr=stderr, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 180
        while "--api-base" not in out.read_text() and time.monotonic() < deadline:
            assert process.poll() is None, f"serve exited: {err.read_text()[-2000:]}"
            time.sleep(0.5)
        api = f"http://127.0.0.1:{port}/v1"
        assert f"  --model hosted_vllm/gemma-3-270m --api-base {api}\n" in out.read_text(), out.read_text()[-2000:]
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=60) == 0
        assert err.read_text().rstrip().endswith("stopped")
    finally:
        if process.poll() is None:
            process.kill()
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=2).close()


def test_serve_warns_on_a_non_loopback_host(monkeypatch, capsys):
    from worldevolver import serve

    def refuse(options, **kwargs):
        raise RuntimeError("not started in tests")

    monkeypatch.setattr(serve, "start_server", refuse)
    assert cli(["serve", "--host", "0.0.0.0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("warning: serving on 0.0.0.0, reachable from other machines, with no --api-key")
    assert "error: not started in tests" in err
    assert serve.is_loopback("127.0.0.1") and serve.is_loopback("localhost") and not serve.is_loopback("0.0.0.0")


def cpu_recipe() -> str:
    """The fenced block of ``docs/serving.md``'s CPU section, exactly as written."""
    section = DOCS.read_text().split("## 0. On a CPU", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```bash\n(.*?)```", section, re.S).group(1)


def test_the_cpu_recipe_of_the_docs_runs_verbatim(tmp_path):
    """The docs' CPU commands, verbatim but for the ports (8000/8001 -> free ones): serve, ask, the paper preset
    and RAWM-φ with the HTTP embedder, then stop; no failed prediction, no timeout."""
    script = cpu_recipe().replace("8000", str(_free_port())).replace("8001", str(_free_port()))
    bindir = _console(tmp_path / "bin").parent
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ['PATH']}", "WORLDEVOLVER_CACHE": str(tmp_path)}
    prelude = "set -euo pipefail\ntrap 'kill $(jobs -p) 2>/dev/null || true' EXIT\n"  # no server outlives a failure
    done = subprocess.run(["bash", "-c", prelude + script], cwd=tmp_path, env=env, text=True, capture_output=True,
                          timeout=3000)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stderr.count("source=logprobs") == 2, done.stderr[-3000:]
    for run in ("we-paper", "rawm"):
        summary = json.loads((tmp_path / "runs" / "cpu" / run / "summary.json").read_text())
        records = transitions(tmp_path / "runs" / "cpu" / run)
        assert summary["n"] == len(records) == 2 and [r["foresight"]["failure"] for r in records] == [None, None]
    assert "Timeout" not in done.stderr and "Traceback" not in done.stderr
    assert done.stderr.count("stopped") == 2, "both servers stopped cleanly on kill (SIGTERM)"
