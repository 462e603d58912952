"""USD per run in the summaries and the report: 0 on the embedded model, null when a price is unknown.

Prediction runs add every record's ``usage.cost_usd`` and ``update_usage.cost_usd``; planning runs every
step's ``agent_usage``, ``wm_usage`` and ``update.usage``. Prices come from litellm's bundled table
(no network). The end-to-end runs here use an OpenAI-priced backbone whose replies are litellm mock
responses (fixed usage per call), recorded, then replayed with no call going out.
"""

from __future__ import annotations

import json
from pathlib import Path

import litellm
import pytest

from worldevolver.cli import main
from worldevolver.evals.plan import metrics as pm
from worldevolver.evals.report.render import planning_table, prediction_table
from worldevolver.evals.runs.records import TransitionRecord
from worldevolver.evals.scoring.summary import PredictSummary, summarize
from worldevolver.lm.usage import Usage
from worldevolver.programs.base import Foresight, UpdateReport

DATA = Path(__file__).parent / "fixtures" / "alfworld_small.json"
PRICED = "openai/gpt-4o-mini"
PROMPT_TOKENS, COMPLETION_TOKENS = 1000, 100


def unit_price() -> float:
    """litellm's bundled price of one mocked call (1000 prompt, 100 completion tokens) of the priced model."""
    prompt, completion = litellm.cost_per_token(model=PRICED, prompt_tokens=PROMPT_TOKENS,
                                                completion_tokens=COMPLETION_TOKENS)
    return prompt + completion


def record(i: int, cost: float | None, update_cost: float | None = 0.0, calls: int = 1) -> TransitionRecord:
    return TransitionRecord(index=i, trajectory_id="t", step=i, action="a", next_observation="p",
                            foresight=Foresight(method="m", prediction="p",
                                                usage=Usage(llm_calls=calls, cost_usd=cost)),
                            exact_match=True, token_f1=1.0,
                            update=UpdateReport(usage=Usage(llm_calls=1, cost_usd=update_cost)))


RUN = {"config": {}, "method": "zero-shot", "model": PRICED, "env": "alfworld", "preset": "paper"}


# ------------------------------------------------------------------ prediction summaries


def test_prediction_cost_adds_predictions_and_updates():
    cost = summarize([record(0, 0.25, 0.5), record(1, 0.25, 0.0)], run=RUN).cost
    assert cost.cost_usd == pytest.approx(1.0) and cost.cost_usd_per_transition == pytest.approx(0.5)


def test_prediction_cost_is_null_when_any_price_is_unknown_and_zero_for_local():
    for records in ([record(0, 0.25), record(1, None)], [record(0, 0.25, None)]):
        cost = summarize(records, run=RUN).cost
        assert cost.cost_usd is None and cost.cost_usd_per_transition is None
    local = summarize([record(0, 0.0, 0.0), record(1, 0.0, 0.0)], run=RUN).cost
    assert local.cost_usd == 0.0 and local.cost_usd_per_transition == 0.0
    empty = summarize([], run=RUN).cost
    assert empty.cost_usd == 0.0 and empty.cost_usd_per_transition is None


def test_a_summary_written_before_cost_reads_back_unchanged():
    stored = summarize([record(0, 0.25)], run=RUN).model_dump()
    for key in ("cost_usd", "cost_usd_per_transition"):
        del stored["cost"][key]
    summary = PredictSummary.model_validate(stored)
    assert summary.model_dump() == stored and summary.cost.cost_usd is None
    assert "| – | – |" in prediction_table([summary])
    fresh = summarize([record(0, None)], run=RUN).model_dump()
    assert fresh["cost"]["cost_usd"] is None and "cost_usd" in fresh["cost"]  # null is written, not left out


# ------------------------------------------------------------------ planning summaries


def _step(agent: float | None, wm: float | None, update: float | None | str = "absent") -> dict:
    row = {"agent_usage": {"llm_calls": 1, "cost_usd": agent}, "wm_usage": {"llm_calls": 1, "cost_usd": wm}}
    if update != "absent":
        row["update"] = {"usage": {"llm_calls": 1, "cost_usd": update}}
    return row


def test_planning_cost_adds_agent_world_model_and_update():
    steps = [_step(0.5, 0.25, 0.25), _step(0.5, 0.0), {"agent_usage": {"llm_calls": 1}}]  # no cost field: 0
    assert pm.step_cost_usd(steps[0]) == 1.0 and pm.cost_usd(steps) == 1.5
    over = pm.overhead(steps)
    assert over["cost_usd"] == 1.5 and over["cost_usd_per_step"] == pytest.approx(0.5)
    assert pm.overhead([])["cost_usd"] == 0.0 and pm.overhead([])["cost_usd_per_step"] is None


@pytest.mark.parametrize("unknown", [_step(None, 0.1), _step(0.1, None), _step(0.1, 0.1, None)])
def test_planning_cost_is_null_when_any_price_is_unknown(unknown):
    over = pm.overhead([_step(0.5, 0.5), unknown])
    assert over["cost_usd"] is None and over["cost_usd_per_step"] is None
    assert pm.PlanOverhead(**over).model_dump()["cost_usd"] is None


def test_planning_table_has_the_cost_columns():
    from types import SimpleNamespace

    over = pm.PlanOverhead(**{**pm.overhead([_step(0.001, 0.0005)]), "agent_steps": 1.0})
    summary = SimpleNamespace(agent="react", world_model="worldevolver", env="alfworld", n_tasks=1, n_steps=1,
                              success_rate=1.0, success_rate_ci95=[1.0, 1.0], success_at_1=1.0,
                              success_at_1_ci95=None, progress_rate=1.0, progress_rate_ci95=[1.0, 1.0],
                              grounding=1.0, exposure_rate=0.0, action_change_rate=0.0, overhead=over)
    table = planning_table([summary])
    assert "| USD/step | USD |" in table.splitlines()[0]
    assert table.splitlines()[2].endswith("| 0.0015 | 0.0015 |")


# ------------------------------------------------------------------ end to end, priced backbone, record then replay


def _reply(messages: list[dict]) -> str:
    system, user = messages[0]["content"], messages[-1]["content"]
    if "Interaction so far:" in user and "world model" not in system:  # the planning agent
        trajectory = user.split("Interaction so far:")[-1]
        return "Thought: next\nAction: " + ("b" if "Action: a" in trajectory else "a")
    return "You open the fridge 1."


def _mock(messages: list[dict]) -> dict:
    text = _reply(messages)
    words = text.split(" ")
    tokens = [w if i == 0 else " " + w for i, w in enumerate(words)]
    choice = {"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": text},
              "logprobs": {"content": [{"token": t, "logprob": -0.05, "top_logprobs": []} for t in tokens]}}
    return {"choices": [choice], "model": "gpt-4o-mini",
            "usage": {"prompt_tokens": PROMPT_TOKENS, "completion_tokens": COMPLETION_TOKENS,
                      "total_tokens": PROMPT_TOKENS + COMPLETION_TOKENS}}


@pytest.fixture
def priced_backbone(monkeypatch):
    """``litellm.completion`` answers every call with a mock response; ``stop()`` makes any call fail."""
    real = litellm.completion
    state = {"calls": 0, "live": True}

    def completion(*args, **kwargs):
        assert state["live"], "a replayed run made a live call"
        state["calls"] += 1
        return real(*args, **kwargs, mock_response=_mock(kwargs["messages"]))

    monkeypatch.setattr(litellm, "completion", completion)
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    state["stop"] = lambda: state.update(live=False)
    return state


def test_a_priced_prediction_run_costs_the_same_recorded_and_replayed(tmp_path, priced_backbone, capsys):
    def run(name: str, mode: str) -> dict:
        out = tmp_path / name
        assert main(["predict", "--data", str(DATA), "--env", "alfworld", "--method", "zero-shot", "--model", PRICED,
                     "--limit", "3", "--out", str(out), "--cache-mode", mode, "--cache-dir", str(tmp_path / "llm"),
                     "--embedder", "none", "--no-progress"]) == 0
        return json.loads((out / "summary.json").read_text())

    recorded = run("recorded", "record")
    calls = priced_backbone["calls"]
    priced_backbone["stop"]()
    replayed = run("replayed", "replay")
    capsys.readouterr()
    assert recorded["config"]["preset"] == "paper" and calls == 3  # one call per transition (log-probs came back)
    for summary in (recorded, replayed):
        assert summary["cost"]["cost_usd"] == pytest.approx(calls * unit_price())
        assert summary["cost"]["cost_usd_per_transition"] == pytest.approx(unit_price())
    assert replayed["cost"]["cost_usd"] == recorded["cost"]["cost_usd"] > 0
    assert main(["report", str(tmp_path / "recorded"), "--plots", str(tmp_path / "plots")]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if PRICED in line)
    assert row.endswith(f"| {unit_price():.3g} | {calls * unit_price():.3g} |")


def test_a_priced_planning_run_prices_every_call(tmp_path, priced_backbone):
    from test_plan import TASKS
    from test_planning_loop import FakeEnv

    from worldevolver.evals.plan.config import PlanConfig
    from worldevolver.evals.plan.run import PlanRun

    def run(name: str, mode: str) -> dict:
        config = PlanConfig(env="alfworld", agent="react", world_model="worldevolver", model=PRICED,
                            foresight="always", out=str(tmp_path / name), trials=1, max_steps=3, progress=False,
                            bootstrap_resamples=50, cache_mode=mode, cache_dir=str(tmp_path / "llm"))
        return PlanRun(config, env=FakeEnv(), tasks=TASKS).run().model_dump()

    recorded = run("recorded", "record")
    calls = priced_backbone["calls"]
    priced_backbone["stop"]()
    replayed = run("replayed", "replay")
    over = recorded["overhead"]
    assert recorded["config"]["preset"] == "paper"  # auto: the LLM factorizer and critic run too
    assert calls == round(over["llm_calls_per_step"] * recorded["n_steps"]) > 0
    assert over["cost_usd"] == pytest.approx(calls * unit_price())
    assert over["cost_usd_per_step"] == pytest.approx(over["cost_usd"] / recorded["n_steps"])
    assert replayed["overhead"]["cost_usd"] == over["cost_usd"]


def test_an_unpriced_backbone_gives_a_null_cost(tmp_path, capsys):
    from fake_provider import install_fake_provider

    install_fake_provider(reply=lambda messages: "You open the fridge 1.")
    out = tmp_path / "run"
    assert main(["predict", "--data", str(DATA), "--env", "alfworld", "--method", "zero-shot", "--model",
                 "fake/model", "--limit", "2", "--out", str(out), "--cache-dir", str(tmp_path / "llm"),
                 "--embedder", "none", "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cost"]["cost_usd"] is None and summary["cost"]["cost_usd_per_transition"] is None
    assert '"cost_usd": null' in capsys.readouterr().out  # the CLI prints the cost block
