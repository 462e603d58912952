"""``--max-connections N`` against a loopback server: the records of a serial run, with requests that overlap.

The server (:mod:`loopback_llm`) answers deterministically after a short latency and counts the most
requests it held at once; the paper preset of WorldEvolver makes the two factorizer calls per
transition that ``predict`` overlaps, and a ``table2`` grid of one-call methods (zero-shot, episodic)
runs its chains side by side in threads.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
from loopback_llm import MODEL, LoopbackLLM
from test_grid import records_of, timeless_tables  # noqa: E402  (tests/ is on sys.path under pytest)

from worldevolver.cli import main
from worldevolver.evals.grid.chains import ChainResult, ChainSpec, comparable
from worldevolver.evals.grid.executor import SerialExecutor, ThreadExecutor, make_executor
from worldevolver.evals.grid.schedule import estimated_cost, longest_first
from worldevolver.evals.grid.table2 import Table2Grid, table2_chains
from worldevolver.evals.predict.config import PredictConfig
from worldevolver.lm import backbone, configure_cache, make_lm
from worldevolver.lm.concurrency import configure_connections, max_connections, run_ordered
from worldevolver.lm.prompt_log import PromptEntry, log_prompt, read_prompts


@pytest.fixture(autouse=True)
def _env(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-loopback")  # openai/ wants a key; the loopback server ignores it
    monkeypatch.setattr(backbone, "_refused", {})
    yield
    configure_connections(1)


@pytest.fixture
def server():
    with LoopbackLLM(latency_s=0.1) as running:
        yield running


def predict_argv(server: LoopbackLLM, out: Path, cache: Path, n: int, limit: int = 6) -> list[str]:
    return ["predict", "--data", "alfworld-small", "--env", "alfworld", "--method", "worldevolver", "--model", MODEL,
            "--api-base", server.url, "--limit", str(limit), "--embedder", "none", "--progress", "none",
            "--cache-mode", "record", "--cache-dir", str(cache), "--out", str(out), "--max-connections", str(n)]


def records(path: Path) -> list[dict]:
    return [comparable(json.loads(line)) for line in path.read_text().splitlines()]


def test_predict_overlaps_the_factorizer_calls_and_keeps_the_serial_records(server, tmp_path):
    assert main(predict_argv(server, tmp_path / "serial", tmp_path / "c1", 1)) == 0
    assert server.max_in_flight == 1
    serial_requests = server.requests
    server.reset_counts()
    assert main(predict_argv(server, tmp_path / "overlap", tmp_path / "c4", 4)) == 0
    assert server.max_in_flight > 1 and server.requests == serial_requests  # overlapped, not more calls
    serial = records(tmp_path / "serial" / "transitions.jsonl")
    assert records(tmp_path / "overlap" / "transitions.jsonl") == serial
    assert any(r["update"]["usage"]["llm_calls"] >= 2 for r in serial)  # the factorizer ran on both sides
    keys = [r["update"]["usage"].get("prompt_keys") for r in records(tmp_path / "overlap" / "transitions.jsonl")]
    assert keys == [r["update"]["usage"].get("prompt_keys") for r in serial] and any(k and len(k) >= 2 for k in keys), \
        "the overlapped calls' replay keys are noted in call order"
    # the same calls in the same order in the store, so a serial replay of the overlapped recording hits every key
    assert [e.key for e in read_prompts(tmp_path / "c4")] == [e.key for e in read_prompts(tmp_path / "c1")]
    server.reset_counts()
    replay = predict_argv(server, tmp_path / "replay", tmp_path / "c4", 1)
    replay[replay.index("record")] = "replay"
    assert main(replay) == 0 and server.requests == 0
    assert records(tmp_path / "replay" / "transitions.jsonl") == serial


def test_a_resumed_run_may_change_max_connections(server, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(predict_argv(server, out, tmp_path / "c", 1, limit=3)) == 0
    assert main(predict_argv(server, out, tmp_path / "c", 4, limit=6)) == 0  # the same run, continued
    assert "resum" in capsys.readouterr().err.lower()
    assert main(predict_argv(server, tmp_path / "whole", tmp_path / "c2", 1, limit=6)) == 0
    assert records(out / "transitions.jsonl") == records(tmp_path / "whole" / "transitions.jsonl")


def table2_argv(servers: list[LoopbackLLM], out: Path, n: int) -> list[str]:
    return ["table2", "--env", "alfworld", "--methods", "zero-shot,episodic", "--orders", "0,1,2,3", "--limit", "3",
            "--model", MODEL, "--api-base", ",".join(s.url for s in servers), "--embedder", "none",
            "--progress", "plain", "--out", str(out), "--max-connections", str(n)]


def test_table2_runs_chains_side_by_side_with_the_serial_records_and_tables(server, tmp_path, capsys):
    with LoopbackLLM(latency_s=0.1) as other:
        servers = [server, other]
        assert main(table2_argv(servers, tmp_path / "serial", 1)) == 0
        assert [s.max_in_flight for s in servers] == [1, 1]
        serial_requests = [s.requests for s in servers]
        for s in servers:
            s.reset_counts()
        assert main(table2_argv(servers, tmp_path / "threads", 4)) == 0
        assert sum(s.max_in_flight for s in servers) > 2  # one call per transition: only chains side by side overlap
        assert [s.requests for s in servers] == serial_requests  # each chain still pinned to its endpoint
    assert min(serial_requests) > 0
    assert records_of(tmp_path / "threads") == records_of(tmp_path / "serial")
    assert timeless_tables(tmp_path / "threads") == timeless_tables(tmp_path / "serial")
    capsys.readouterr()
    assert main(table2_argv(servers, tmp_path / "threads", 2)) == 0  # another N: the finished chains count
    assert "8 of 8 chain(s) already done" in capsys.readouterr().err


def test_the_embedded_model_refuses_more_than_one_connection(tmp_path, capsys):
    argv = ["predict", "--data", "alfworld-small", "--env", "alfworld", "--method", "zero-shot", "--limit", "1",
            "--max-connections", "2", "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--max-connections 2 needs a served backbone" in err
    assert not (tmp_path / "run").exists()
    assert main(["table2", "--env", "alfworld", "--methods", "zero-shot", "--orders", "0", "--max-connections", "3",
                 "--out", str(tmp_path / "grid")]) == 2
    assert "needs a served backbone" in capsys.readouterr().err
    with pytest.raises(ValueError, match="greater than or equal to 1"):
        PredictConfig(data="alfworld-small", env="alfworld", model=MODEL, max_connections=0)


def test_requests_in_flight_are_bounded_by_the_process_wide_slots(server, tmp_path):
    configure_cache("live", tmp_path)
    lm = make_lm(MODEL, api_base=server.url, max_tokens=8)
    configure_connections(2)
    assert max_connections() == 2
    replies = run_ordered([lambda i=i: lm(messages=[{"role": "user", "content": f"q{i}"}])[0] for i in range(6)],
                          workers=6)
    assert len(replies) == 6 and server.requests == 6
    assert server.max_in_flight == 2  # six threads, two slots
    with pytest.raises(ValueError, match="positive integer"):
        configure_connections(0)


def entry(key: str) -> PromptEntry:
    return PromptEntry(key=key * 64, model="m", messages=[])


def test_run_ordered_overlaps_calls_but_keeps_results_and_prompt_lines_in_call_order(tmp_path):
    second_logged = threading.Event()

    def first():
        assert second_logged.wait(10), "the calls did not overlap"  # the second call ran meanwhile
        log_prompt(tmp_path, entry("a"))
        return "first"

    def second():
        log_prompt(tmp_path, entry("b"))  # logged before the first call's line, written after it
        second_logged.set()
        return "second"

    assert run_ordered([first, second], workers=2) == ["first", "second"]
    assert [e.key[0] for e in read_prompts(tmp_path)] == ["a", "b"]

    def fails(tag):
        def call():
            log_prompt(tmp_path, entry(tag))
            raise RuntimeError(tag)
        return call

    with pytest.raises(RuntimeError, match="c"):  # the first failure in call order, later lines dropped
        run_ordered([lambda: log_prompt(tmp_path, entry("9")), fails("c"), fails("d")], workers=3)
    assert [e.key[0] for e in read_prompts(tmp_path)] == ["a", "b", "9", "c"]
    assert run_ordered([lambda: 1, lambda: 2], workers=1) == [1, 2]


def grid_specs(tmp_path: Path, methods: list[str], limit: int | None) -> list[ChainSpec]:
    base = PredictConfig(env="alfworld", data="alfworld-small", model=MODEL, api_base="http://127.0.0.1:9/v1",
                         embedder="none", limit=limit, out=str(tmp_path)).model_dump()
    for key in ("env", "data", "method", "order_seed", "out"):
        base.pop(key)
    grid = Table2Grid(envs=["alfworld"], data=["alfworld-small"], methods=methods, orders=[0, 1], base=base,
                      out=str(tmp_path))
    return table2_chains(grid)


def test_longest_chains_go_first_ties_in_grid_order(tmp_path):
    specs = grid_specs(tmp_path, ["retrieval-copy", "zero-shot", "worldevolver"], limit=None)
    ordered = [s.name for s in longest_first(specs)]
    assert ordered == ["alfworld-worldevolver-kme5-kms1-order0", "alfworld-worldevolver-kme5-kms1-order1",
                       "alfworld-zero-shot-kme5-kms1-order0", "alfworld-zero-shot-kme5-kms1-order1",
                       "alfworld-retrieval-copy-kme5-kms1-order0", "alfworld-retrieval-copy-kme5-kms1-order1"]
    # the paper preset's WorldEvolver costs 4 calls per transition (prediction, g twice, critic), zero-shot 1
    costs = {s.config.method: estimated_cost(s) for s in specs}
    assert costs["worldevolver"] == pytest.approx(costs["zero-shot"] * 4.1 / 1.1)
    short = grid_specs(tmp_path, ["worldevolver"], limit=2)[0]
    assert estimated_cost(short) < costs["retrieval-copy"]  # 2 transitions x 4.1 < 217 x 0.1
    assert [s.name for s in longest_first([short, *specs])][-3:] == [
        "alfworld-retrieval-copy-kme5-kms1-order0", "alfworld-retrieval-copy-kme5-kms1-order1", short.name]


def test_make_executor_picks_threads_for_several_connections_and_reports_a_raising_chain(tmp_path):
    assert isinstance(make_executor(1, max_connections=4), ThreadExecutor)
    assert isinstance(make_executor(1, max_connections=1), SerialExecutor)
    assert isinstance(make_executor(1, max_connections=4, work=False), SerialExecutor)
    with pytest.raises(ValueError, match="--max-connections"):
        make_executor(1, max_connections=0)

    def fn(spec: ChainSpec) -> ChainResult:
        if spec.name.endswith("order1"):
            raise OSError("disk on fire")
        return ChainResult(name=spec.name, status="done")

    specs = grid_specs(tmp_path, ["zero-shot"], limit=1)
    seen: dict[str, ChainResult] = {}
    ThreadExecutor(2, fn).run(specs, lambda spec, result: seen.__setitem__(spec.name, result))
    assert seen[specs[0].name].status == "done"
    assert seen[specs[1].name].status == "error" and "OSError: disk on fire" in seen[specs[1].name].error
