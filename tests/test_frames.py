"""Record frames: every field of every record survives the frame and its CSV / Parquet files.

The run builders here (:func:`predict_run`, :func:`plan_run`) make small real run folders offline
(a scripted world model, the expert on a fake environment); the export and report tests reuse them.
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest
from test_planning_loop import FakeEnv, ScriptedWorldModel

from worldevolver.evals import plan_frame as package_plan_frame
from worldevolver.evals import records_frame as package_records_frame
from worldevolver.evals.export.frames import (
    PLAN_KINDS,
    model_of_file,
    plan_frame,
    read_frame,
    read_records,
    records_frame,
    to_records,
    write_frame,
)
from worldevolver.evals.plan.config import PlanConfig
from worldevolver.evals.plan.run import PlanRun
from worldevolver.evals.plan.trials import TrialRecord
from worldevolver.evals.predict.config import PredictConfig
from worldevolver.evals.predict.run import PredictRun
from worldevolver.evals.runs.records import TransitionRecord, read_jsonl
from worldevolver.lm.usage import Usage
from worldevolver.memory.semantic import SEMANTIC_FORMAT
from worldevolver.memory.store import save_json
from worldevolver.programs.agents import ExpertPolicy
from worldevolver.programs.base import Foresight, Grounding, Query, UpdateReport, WorldModelProgram
from worldevolver.programs.planning import StepRecord

DATA = Path(__file__).parent / "fixtures" / "alfworld_small.json"
RULE_KEY = "take-keeps-location"


class Varied(WorldModelProgram):
    """Predictions that fill every record field a different way (q missing on every third, rules, extras)."""

    name = "varied"
    uses_llm = False

    def __init__(self):
        super().__init__("varied")
        self.n = 0

    def _predict(self, query: Query) -> Foresight:
        self.n += 1
        q = None if self.n % 3 == 0 else 0.3 + 0.6 * ((self.n * 7) % 10) / 10
        exact = self.n % 4 == 0
        return Foresight(
            method=self.name, prediction=query.observation if exact else f"json:you {query.action}, \"quoted\"",
            confidence=q, mean_logprob=math.log(q) if q else None,
            confidence_source="logprobs" if q else "unavailable", visible=bool(q and q > 0.5),
            grounding=Grounding(rule_keys=[RULE_KEY] if self.n % 2 else [], retrieved=[f"t:{self.n}"],
                                retrieved_next=["You arrive."], retrieval_ms=0.25),
            usage=Usage(llm_calls=1, prompt_tokens=100 + self.n, completion_tokens=7, latency_s=0.5, cost_usd=None),
            failed=self.n == 5, failure="empty reply" if self.n == 5 else None,
            extra={"n": self.n, "nested": {"a": [1, 2.5, None]}, "flag": True} if self.n % 2 else {})

    def update(self, query: Query, foresight: Foresight, next_observation: str) -> UpdateReport:
        mismatch = None if self.n == 2 else self.n % 2 == 0
        return UpdateReport(usage=Usage(llm_calls=0, latency_s=0.001), mismatch=mismatch, critic_ran=self.n % 2 == 1,
                            failures=["critic said no"] if self.n == 3 else [])


def predict_run(tmp_path: Path, name: str = "pred", limit: int = 12) -> Path:
    """A finished prediction run folder (scripted predictions, no embedder) with one rule in semantic.json."""
    config = PredictConfig(data=str(DATA), env="alfworld", out=str(tmp_path / name), embedder="none", progress="none",
                           limit=limit, method="varied")
    PredictRun(config, program=Varied()).run().model_dump()
    rule = {"key": RULE_KEY, "text": "Taking an object keeps you where you are.", "evidence": 0.75,
            "created_step": 1, "updated_step": 3, "n_support": 3, "n_contradict": 1, "n_emitted": 2,
            "source_mismatches": []}
    save_json(tmp_path / name / "semantic.json", SEMANTIC_FORMAT,
              {"env": "ALFWorld", "k_ms": 1, "clock": 12, "rules": [rule], "pending": [], "n_critic_calls": 6,
               "n_critic_failures": 0})
    return tmp_path / name


class _Task:
    def __init__(self, id: str, task_type: str = "pick", difficulty: str = "easy"):
        self.id, self.task_type, self.difficulty, self.subgoals = id, task_type, difficulty, []


def plan_run(tmp_path: Path, name: str = "plan") -> Path:
    """A finished planning run folder: the expert with a scripted world model, 2 tasks x 2 trials."""
    config = PlanConfig(env="alfworld", agent="expert", world_model="scripted", out=str(tmp_path / name), trials=2,
                        max_steps=4, progress="none", bootstrap_resamples=50)
    PlanRun(config, env=FakeEnv(), agent=ExpertPolicy(p=0.3), world_model=ScriptedWorldModel([]),
            tasks=[_Task("t1"), _Task("t2", "heat", "hard")]).run().model_dump()
    return tmp_path / name


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("runs")
    return predict_run(base), plan_run(base)


def test_records_frame_round_trips_every_field(runs):
    folder, _ = runs
    records, _ = read_jsonl(folder / "transitions.jsonl")
    frame = records_frame(folder)
    assert len(frame) == len(records) == 12
    assert "foresight.usage.prompt_tokens" in frame.columns and "update.usage.latency_s" in frame.columns
    assert frame["foresight.usage.prompt_tokens"].dtype.kind == "i" and frame["exact_match"].dtype == bool
    assert frame["foresight.confidence"].isna().sum() == 4  # q missing on every third prediction: NaN in the frame
    assert to_records(frame, TransitionRecord) == records
    assert any(r.foresight.extra for r in records) and any(r.update.mismatch is None for r in records)
    assert package_records_frame(folder).equals(frame)  # worldevolver.evals.records_frame


@pytest.mark.parametrize("kind", ["steps", "trials"])
def test_plan_frame_round_trips(runs, kind):
    _, folder = runs
    name, model = PLAN_KINDS[kind]
    records, _ = read_jsonl(folder / name, model)
    frame = plan_frame(folder, kind)
    assert len(frame) == len(records) > 0
    assert to_records(frame, model) == records
    assert package_plan_frame(folder, kind).equals(frame)
    if kind == "steps":
        assert {"agent_usage.llm_calls", "update.usage.llm_calls", "llm_calls"} <= set(frame.columns)
        assert any(r.update is not None for r in records)


@pytest.mark.parametrize("suffix", ["csv", "parquet"])
def test_files_read_back_to_the_same_records(runs, tmp_path, suffix):
    pred, plan = runs
    cases = [(records_frame(pred), TransitionRecord, "transitions"),
             (plan_frame(plan, "steps"), StepRecord, "steps"), (plan_frame(plan, "trials"), TrialRecord, "trials")]
    for frame, model, kind in cases:
        path = write_frame(frame, tmp_path / f"run.{kind}.{suffix}")
        assert model_of_file(path) is model
        assert read_records(path) == to_records(frame, model)
        back = read_frame(path)
        pd.testing.assert_frame_equal(back, frame)


def test_csv_keeps_empty_strings_and_marker_text_apart_from_missing(tmp_path):
    record = TransitionRecord(index=0, trajectory_id="007", step=0, task_type="", action="json:[1]",
                              next_observation="1", exact_match=False, token_f1=0.0,
                              foresight=Foresight(method="m", prediction="", failure=None, extra={"k": ""}))
    path = write_frame(pd.DataFrame([*records_frame_rows([record])]), tmp_path / "x.transitions.csv")
    (back,) = read_records(path)
    assert back == record and back.trajectory_id == "007" and back.task_type == "" and back.foresight.failure is None


def records_frame_rows(records):
    from worldevolver.evals.export.frames import flatten

    return [flatten(r) for r in records]


def test_errors_are_one_line(tmp_path):
    with pytest.raises(FileNotFoundError, match="no transitions.jsonl"):
        records_frame(tmp_path)
    with pytest.raises(KeyError, match="steps or trials"):
        plan_frame(tmp_path, "episodes")
    with pytest.raises(ValueError, match=r"\.csv or \.parquet"):
        write_frame(pd.DataFrame(), tmp_path / "x.transitions.xlsx")
    with pytest.raises(ValueError, match="does not say its records"):
        model_of_file(tmp_path / "run.csv")
    bad = tmp_path / "run.trials.csv"
    bad.write_text("task_id,won\nt1,maybe\n")
    with pytest.raises(ValueError, match="does not hold TrialRecord rows"):
        read_records(bad)


FORMULAS = ["=HYPERLINK(\"http://x\",\"y\")", "+1+1", "-2+3", "@SUM(A1)", "\tindented", "\rreturn", "'quoted",
            "''twice", "plain", "json-ish", "a=b"]


def test_csv_cells_are_escaped_against_formula_injection_and_read_back(tmp_path):
    import csv

    records = [TransitionRecord(index=i, trajectory_id=f"t{i}", step=0, action=text, next_observation=text,
                                foresight=Foresight(method="m", prediction=text, mean_logprob=-0.5,
                                                    extra={"cell": text}),
                                exact_match=True, token_f1=1.0)
               for i, text in enumerate(FORMULAS)]
    frame = pd.DataFrame(records_frame_rows(records))
    path = write_frame(frame, tmp_path / "x.transitions.csv")
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    for row, text in zip(rows, FORMULAS, strict=True):
        for column in ("action", "foresight.prediction", "next_observation"):
            cell = row[column]
            assert not cell.startswith(("=", "+", "-", "@", "\t", "\r")), (column, cell)
            assert cell == ("'" + text if text.startswith(("=", "+", "-", "@", "\t", "\r", "'")) else text)
        assert row["foresight.mean_logprob"] == "-0.5"  # a number stays a number
    assert read_records(path) == records
    pd.testing.assert_frame_equal(read_frame(path), frame_of_records(records))
    parquet = write_frame(frame, tmp_path / "x.transitions.parquet")
    assert pd.read_parquet(parquet)["action"].tolist() == FORMULAS  # Parquet is written as it is


def frame_of_records(records):
    from worldevolver.evals.export.frames import frame_of

    return frame_of(records, TransitionRecord)
