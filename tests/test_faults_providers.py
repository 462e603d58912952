"""Provider faults through whole runs, against tiny OpenAI-compatible stubs on 127.0.0.1.

401 stops a run at its first call (exit 2); a server that never answers times out after ``--timeout``,
each prediction or step is retried, then recorded as a failure, and N in a row stop the run (exit 1);
500 then 200 is retried and the run succeeds (exit 0). Every loop is bounded, every socket loopback.
"""

from __future__ import annotations

import json
import time

import pytest
from test_faults import DATA, Task, canonical
from test_lm_errors_http import scripted, silent  # noqa: F401 - the loopback servers, as fixtures
from test_planning_loop import FakeEnv

from worldevolver.cli import main
from worldevolver.evals.plan.config import PlanConfig
from worldevolver.evals.plan.run import PlanRun
from worldevolver.evals.runs.folder import RunStopped
from worldevolver.lm import backbone


@pytest.fixture(autouse=True)
def fast_retries(monkeypatch):
    monkeypatch.setattr(backbone, "BACKOFF_BASE_S", 0.05)
    monkeypatch.setattr(backbone, "_refused", {})
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")


def predict(url: str, out, *extra: str) -> list[str]:
    return ["predict", "--data", str(DATA), "--env", "alfworld", "--method", "zero-shot", "--model", "openai/m",
            "--api-base", url, "--preset", "paper", "--timeout", "1", "--embedder", "none", "--no-progress",
            "--out", str(out), "--cache-dir", str(out.parent / "cache"), *extra]


def test_401_stops_the_run_at_the_first_call(scripted, tmp_path, capsys):  # noqa: F811
    server = scripted(401, 401, 401)
    assert main(predict(server.url, tmp_path / "run")) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("stopped: provider error (authentication)") and "\n" not in err
    assert server.hits == 1 and "0 transition(s) kept" in err


def test_a_hanging_server_times_out_and_consecutive_failures_stop_the_run(silent, tmp_path, capsys):  # noqa: F811
    start = time.perf_counter()
    assert main(predict(silent.url, tmp_path / "run", "--max-consecutive-failures", "2")) == 1
    elapsed = time.perf_counter() - start
    err = capsys.readouterr().err.strip()
    assert err.startswith("stopped: 2 consecutive failed predictions (last: ") and "\n" not in err
    assert elapsed < 30 and len(silent.accepted) == 6  # 2 predictions x 3 attempts of 1 s each


def test_500_then_200_is_retried_and_the_run_succeeds(scripted, tmp_path, capsys):  # noqa: F811
    server = scripted(500)
    assert main(predict(server.url, tmp_path / "run", "--limit", "3")) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["failures"] == 0 and shown["n"] == 3 and server.hits >= 4


def test_failed_predictions_make_the_exit_code_1_unless_allowed(scripted, tmp_path, capsys):  # noqa: F811
    server = scripted(*[500] * 3)  # the first prediction's three attempts
    assert main(predict(server.url, tmp_path / "a", "--limit", "2")) == 1
    assert json.loads(capsys.readouterr().out)["failures"] == 1
    server.plan = [500] * 3
    assert main(predict(server.url, tmp_path / "b", "--limit", "2", "--allow-failures")) == 0
    shown = capsys.readouterr()
    assert json.loads(shown.out)["failures"] == 1 and "1 prediction(s) failed" in shown.err
    rows = [canonical(json.loads(line)) for line in (tmp_path / "b" / "transitions.jsonl").read_text().splitlines()]
    first, second = rows[0]["foresight"], rows[1]["foresight"]
    assert first["failed"] and "500" in first["failure"] and not second["failed"]


def plan(url: str, out, **kw) -> PlanRun:
    config = PlanConfig(env="alfworld", agent="react", world_model="none", model="openai/m", api_base=url, timeout=1,
                        out=str(out), trials=1, max_steps=4, progress=False, bootstrap_resamples=20,
                        cache_dir=str(out.parent / "cache"), **kw)
    return PlanRun(config, env=FakeEnv(), tasks=[Task("t1"), Task("t2")])


def test_planning_stops_on_401_and_on_consecutive_failed_steps(scripted, silent, tmp_path):  # noqa: F811
    server = scripted(401)
    with pytest.raises(RunStopped, match=r"stopped: provider error \(authentication\)") as info:
        plan(server.url, tmp_path / "a").run().model_dump()
    assert info.value.exit_code == 2 and server.hits == 1
    with pytest.raises(RunStopped, match=r"stopped: 2 consecutive failed agent steps") as info:
        plan(silent.url, tmp_path / "b", max_consecutive_failures=2).run().model_dump()
    assert info.value.exit_code == 1 and len(silent.accepted) == 6
