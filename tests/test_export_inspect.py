"""``worldevolver export --format inspect``: real inspect_ai logs, read back with inspect_ai's own reader."""

from __future__ import annotations

import json
import sys

import pytest
from test_frames import RULE_KEY, plan_run, predict_run

from worldevolver.cli import main
from worldevolver.evals.export.common import MissingExtraError
from worldevolver.evals.export.inspect_log import export_inspect, run_log
from worldevolver.evals.plan.trials import TrialRecord
from worldevolver.evals.runs.records import read_jsonl
from worldevolver.programs.planning import StepRecord

pytest.importorskip("inspect_ai")
from inspect_ai.log import read_eval_log  # noqa: E402


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    base = tmp_path_factory.mktemp("export")
    pred, plan = predict_run(base), plan_run(base)
    assert main(["export", "--format", "inspect", str(pred), str(plan), "--out", str(base / "logs")]) == 0
    logs = {p.name.split("_")[1]: p for p in (base / "logs").glob("*.eval")}
    return pred, plan, logs


def test_prediction_run_round_trips_through_inspect_reader(exported):
    pred, _, logs = exported
    log = read_eval_log(str(logs["worldevolver-predict-alfworld-varied"]))
    records, _ = read_jsonl(pred / "transitions.jsonl")
    summary = json.loads((pred / "summary.json").read_text())
    assert log.status == "success" and log.eval.model == "local/gemma-3-270m"
    assert log.eval.task_args["method"] == "varied" and log.eval.metadata["summary"]["n"] == len(records)
    assert len(log.samples) == len(records) == log.results.total_samples
    metrics = {s.name: s.metrics["mean"].value for s in log.results.scores}
    assert metrics["exact_match"] == pytest.approx(summary["exact_match"])
    assert metrics["token_f1"] == pytest.approx(summary["token_f1_mean"])
    assert "cosine" not in metrics  # the run had no embedder
    for sample, record in zip(log.samples, records, strict=True):
        assert sample.id == record.index + 1 and sample.epoch == 1
        assert sample.target == record.next_observation and sample.output.completion == record.foresight.prediction
        text = sample.input[0].text
        assert text.endswith(f"Action: {record.action}") and "Current observation:" in text
        assert sample.metadata["input_source"] == "data"
        assert sample.scores["exact_match"].value == float(record.exact_match)
        assert sample.scores["token_f1"].value == round(record.token_f1, 4), "rounded for the viewer's chips"
        assert sample.scores["token_f1"].metadata["value"] == record.token_f1
        meta, fs = sample.metadata, record.foresight
        assert meta["confidence"] == fs.confidence and meta["visible"] == fs.visible
        assert meta["retrieved"] == fs.grounding.retrieved and meta["rule_keys"] == fs.grounding.rule_keys
        assert meta["usage"]["prompt_tokens"] == fs.usage.prompt_tokens == sample.output.usage.input_tokens
        assert meta["extra"] == fs.extra and meta["update_failures"] == record.update.failures
        if fs.grounding.rule_keys:
            (rule,) = meta["rules_shown"]
            assert rule["key"] == RULE_KEY and rule["evidence"] == 0.75 and rule["text"].startswith("Taking")
        assert [e.event for e in sample.events] == ["sample_init", "model", "score", "score"]
        assert sample.events[1].output.completion == record.foresight.prediction


def test_planning_run_samples_are_episodes_with_trials_as_epochs(exported):
    _, plan, logs = exported
    log = read_eval_log(str(logs["worldevolver-plan-alfworld-expert-scripted"]))
    trials, _ = read_jsonl(plan / "trials.jsonl", TrialRecord)
    steps, _ = read_jsonl(plan / "steps.jsonl", StepRecord)
    assert len(log.samples) == len(trials) == 4 and log.eval.config.epochs == 2
    assert sorted((s.id, s.epoch) for s in log.samples) == [(1, 1), (1, 2), (2, 1), (2, 2)]
    success = next(s for s in log.results.scores if s.name == "success")
    assert set(success.metrics) == {"mean", "best_of_l", "success_at_1"}
    by_trial = {(s.metadata["task_id"], s.metadata["trial"]): s for s in log.samples}  # the writer orders by epoch
    for trial in trials:
        sample = by_trial[(trial.task_id, trial.trial)]
        episode = [s for s in steps if (s.task_id, s.trial) == (trial.task_id, trial.trial)]
        assert sample.id == ["t1", "t2"].index(trial.task_id) + 1 and sample.epoch == trial.trial + 1
        assert sample.scores["success"].value == float(trial.won)
        assert sample.scores["progress"].value == round(trial.progress, 4)
        assert sample.scores["progress"].metadata["value"] == trial.progress and sample.scores["success"].explanation
        assert sample.input[0].text == episode[0].observation
        assert sample.output.completion.splitlines() == [s.final_action for s in episode]
        assert [r["final_action"] for r in sample.metadata["step_records"]] == [s.final_action for s in episode]
        shown = [m for m in sample.messages if (m.metadata or {}).get("foresight")]
        assert len(shown) == sum(s.exposed and bool(s.foresight_shown) for s in episode) > 0
        assert sum(e.event == "model" for e in sample.events) == len(episode) + len(shown)


def test_export_is_reproducible_and_checks_every_folder_first(exported, tmp_path, capsys):
    pred, plan, logs = exported
    again = export_inspect([pred, plan], tmp_path / "again")
    assert sorted(p.name for p in again) == sorted(p.name for p in logs.values())
    assert main(["export", str(pred), str(tmp_path), "--out", str(tmp_path / "bad")]) == 2
    assert "no summary.json" in capsys.readouterr().err and not (tmp_path / "bad").exists()


def test_missing_inspect_ai_is_a_one_line_error(exported, monkeypatch):
    pred, _, _ = exported
    monkeypatch.setitem(sys.modules, "inspect_ai.log", None)  # import inspect_ai.log raises ImportError
    with pytest.raises(MissingExtraError, match=r"pip install 'worldevolver\[inspect\]'"):
        run_log(pred)


def test_input_falls_back_to_the_action_when_the_data_file_is_gone(tmp_path):
    pred = predict_run(tmp_path, limit=3)
    summary = json.loads((pred / "summary.json").read_text())
    summary["config"]["data"] = str(tmp_path / "gone.json")
    (pred / "summary.json").write_text(json.dumps(summary))
    log = run_log(pred)
    assert all(s.metadata["input_source"] == "record" for s in log.samples)
    assert log.samples[0].input[0].text.startswith("Action: ")


class UnitEmbedder:
    """Texts as unit vectors: [1, 0] when they mention "you", else [0, 1] (cosine 1 or 0)."""

    def embed(self, texts):
        import numpy as np

        return np.asarray([[1.0, 0.0] if "you" in t.lower() else [0.0, 1.0] for t in texts])


def test_cosine_is_scored_per_transition_with_the_runs_embedder(tmp_path, monkeypatch):
    from worldevolver.evals.export import inspect_predict as export_inspect_predict

    pred = predict_run(tmp_path, limit=4)
    monkeypatch.setattr(export_inspect_predict, "make_embedder", lambda name, api_base=None: UnitEmbedder())
    log = run_log(pred)
    records, _ = read_jsonl(pred / "transitions.jsonl")
    expected = [float(("you" in r.foresight.prediction.lower()) == ("you" in r.next_observation.lower()))
                for r in records]
    assert [s.scores["cosine"].value for s in log.samples] == expected
    assert run_log(pred, cosine=False).samples[0].scores.keys() == {"exact_match", "token_f1"}


def test_samples_carry_the_recorded_prompt_and_explained_scores(tmp_path):
    """A run recorded with --cache-mode record: each sample's input is the call's messages as the provider got them."""
    from fake_provider import install_fake_provider

    sent: list[list[dict]] = []
    install_fake_provider("fake", reply=lambda messages: (sent.append(messages), "You arrive at shelf 2.")[1])
    runs = {}
    for mode in ("record", "replay"):
        out = tmp_path / mode
        argv = ["predict", "--data", "alfworld-small", "--env", "alfworld", "--method", "zero-shot", "--limit", "3",
                "--model", "fake/model", "--preset", "paper", "--embedder", "none", "--no-progress",
                "--cache-mode", mode, "--cache-dir", str(tmp_path / "llm"), "--out", str(out)]
        assert main(argv) == 0
        runs[mode] = run_log(out)
    assert len(sent) == 3, "the replay made no call"
    from worldevolver.lm import ReplayStore

    recorded = set(ReplayStore(tmp_path / "llm", "replay").export_records())
    for mode, log in runs.items():
        records = [json.loads(line) for line in (tmp_path / mode / "transitions.jsonl").read_text().splitlines()]
        keys = [r["foresight"]["usage"]["prompt_keys"] for r in records]
        assert keys == [[s.metadata["prompt_key"]] for s in log.samples], \
            "each record keeps the replay key of its call: the exact link to its prompt"
        for sample, messages in zip(log.samples, sent, strict=True):
            assert [(m.role, m.text) for m in sample.input] == [(m["role"], m["content"]) for m in messages]
            assert sample.metadata["input_source"] == "recorded call" and sample.metadata["prompt_key"] in recorded
            assert "Current observation:" in sample.metadata["query"], "the rebuilt query stays as metadata"
            assert sample.events[1].input == sample.input
            f1 = sample.scores["token_f1"]
            assert f1.value == round(f1.metadata["value"], 4) and f1.explanation.endswith(
                f"(precision {f1.metadata['overlap']}/{f1.metadata['predicted_tokens']}, recall "
                f"{f1.metadata['overlap']}/{f1.metadata['gold_tokens']})")
    summary = json.loads((tmp_path / "record" / "summary.json").read_text())
    metrics = {s.name: s.metrics["mean"].value for s in runs["record"].results.scores}
    assert metrics["token_f1"] == pytest.approx(summary["token_f1_mean"], rel=1e-12), "means of the exact values"


def test_a_damaged_prompt_log_is_a_one_line_error(tmp_path):
    from worldevolver.lm.errors import CorruptCacheError
    from worldevolver.lm.prompt_log import PROMPTS_FILE, read_prompts

    (tmp_path / PROMPTS_FILE).write_text('{"key": "nope"}\n{"key": "unfinished')
    with pytest.raises(CorruptCacheError, match=r"line 1 is not a prompt entry"):
        read_prompts(tmp_path)
    (tmp_path / PROMPTS_FILE).write_text('{"key": "unfinished')
    assert read_prompts(tmp_path) == [], "an unfinished last line (a killed writer) is left out"


def test_plan_step_events_show_the_recorded_policy_prompts():
    """Each policy call's event is the recorded call whose last message holds the step's view and whose reply holds
    its action, in call order; a step without one keeps its observation."""
    from datetime import UTC, datetime

    from worldevolver.evals.export.inspect_plan import step_events
    from worldevolver.evals.export.inspect_prompts import PromptMatcher
    from worldevolver.lm.prompt_log import PromptEntry

    def entry(n: int, last: str, reply: str, model: str = "openai/m") -> PromptEntry:
        messages = [{"role": "system", "content": "You are an agent."}, {"role": "user", "content": last}]
        return PromptEntry(key=f"{n:064x}", model=model, reply=reply, messages=messages)

    steps = [StepRecord(task_id="t", trial=0, step=0, observation="You see a fridge 1.", draft_action="open fridge 1",
                        final_action="go to fridge 1", exposed=True, foresight_shown="If you open fridge 1: closed."),
             StepRecord(task_id="t", trial=0, step=1, observation="You are at fridge 1.", draft_action="open fridge 1",
                        final_action="open fridge 1")]
    log = [entry(1, "History\nYou see a fridge 1.\nAction:", "Thought: go\nAction: open fridge 1"),
           entry(2, "You see a fridge 1. If you open fridge 1: closed.", "go to fridge 1"),
           entry(3, "You see a fridge 1.\nAction:", "open fridge 1", model="openai/other")]  # another model's
    events = step_events(steps, "openai/m", datetime.now(UTC), PromptMatcher(log, "openai/m", "http://x/v1"))
    calls = [e for e in events if e.event == "model"]
    assert [m.text for m in calls[0].input] == ["You are an agent.", "History\nYou see a fridge 1.\nAction:"]
    assert calls[1].input[-1].text == "You see a fridge 1. If you open fridge 1: closed."
    assert [m.text for m in calls[2].input] == ["You are at fridge 1."], "no recorded call: the step's view"


def test_a_records_key_picks_its_call_among_calls_with_the_same_texts():
    """Two recorded calls with the same last message and reply (two runs in one store): the record's key decides;
    without keys, the first unused call in order is taken."""
    from worldevolver.evals.export.inspect_prompts import PromptMatcher
    from worldevolver.lm.prompt_log import PromptEntry

    def entry(n: int, system: str) -> PromptEntry:
        messages = [{"role": "system", "content": system}, {"role": "user", "content": "Action: open fridge 1"}]
        return PromptEntry(key=f"{n:064x}", model="openai/m", reply="The fridge 1 is open.", messages=messages)

    log = [entry(1, "run A"), entry(2, "run B")]
    keyed = PromptMatcher(log, "openai/m")
    assert keyed.find(["open fridge 1"], "The fridge 1 is open.", (f"{2:064x}",)).messages[0]["content"] == "run B"
    assert keyed.find(["open fridge 1"], "The fridge 1 is open.", (f"{2:064x}",)).messages[0]["content"] == "run A", \
        "a key already used falls back to the texts"
    unkeyed = PromptMatcher(log, "openai/m")
    assert unkeyed.find(["open fridge 1"], "The fridge 1 is open.").messages[0]["content"] == "run A"
    assert PromptMatcher(log, "openai/m").find(["x"], "The fridge 1 is open.", (f"{9:064x}",)) is None
