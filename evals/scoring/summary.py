"""Summaries of prediction runs, computed only from their transition records (so they can be recomputed).

:class:`PredictSummary` is the schema of a prediction run's ``summary.json`` (its ``model_dump()`` is the
file's content, key for key); :class:`SweepSummary` is that of a sweep folder.
"""

from __future__ import annotations

from collections import OrderedDict, defaultdict
from collections.abc import Iterable, Sequence
from typing import Any, Literal

from pydantic import BaseModel, Field, model_serializer

from worldevolver.evals.runs.records import RecordsMark, TransitionRecord
from worldevolver.evals.scoring.metrics import (
    c_index,
    cosine_similarities,
    ece_f1,
    micro_f1,
    retention_curve,
    safe_mean,
)
from worldevolver.lm.usage import Usage
from worldevolver.programs.base import BUDGETS
from worldevolver.text import normalize


class Scores(BaseModel):
    """EM and token F1 of a set of transitions."""

    n: int
    exact_match: float
    token_f1_mean: float
    token_f1_micro: float


class MacroScores(BaseModel):
    """EM and token F1 averaged over trajectories (each trajectory weighs the same)."""

    n_trajectories: int
    exact_match: float | None
    token_f1_mean: float | None


class TrajectoryEM(BaseModel):
    trajectory_id: str
    exact_match: float


class RetentionPoint(BaseModel):
    """EM and F1 of the ``fraction`` most confident predictions."""

    fraction: float
    n: int
    exact_match: float
    token_f1_mean: float
    min_confidence: float | None


class Calibration(BaseModel):
    n_with_confidence: int
    sources: list[str]
    retention: list[RetentionPoint]
    ece_f1: float | None
    f1_c_index: float | None
    visible_fraction: float | None


class RetrievalAccuracy(BaseModel):
    """Top-1 retrieved next observation equal to the gold one, over retrieving steps and over all."""

    n_retrieved: int
    accuracy: float | None
    accuracy_over_all: float | None


class PredictCost(BaseModel):
    """Time, calls, tokens and USD of a run (per transition: prediction plus memory update).

    ``cost_usd`` sums every record's ``usage.cost_usd`` and ``update_usage.cost_usd`` (litellm's bundled
    price table): 0.0 on the embedded model, None when any call's price is unknown. Summaries written
    before cost was kept have neither key, and read back and dump without them.
    ``reused_prompt_share``: the share of prompt tokens (prediction and update calls) the provider
    served from its prompt cache (the embedded model: the KV-cache prefix kept from the previous
    call); None without prompt tokens; absent from summaries written before it was kept.
    """

    seconds_per_transition: float | None
    predict_seconds_per_transition: float | None
    total_seconds: float | int
    llm_calls_per_transition: float | None
    predict_llm_calls_per_transition: float | None
    prompt_tokens_per_transition: float | None
    completion_tokens_per_transition: float | None
    peak_prompt_tokens_per_call: int
    retrieval_ms_per_call: float | None
    cost_usd: float | None = None
    cost_usd_per_transition: float | None = None
    reused_prompt_share: float | None = None

    @model_serializer(mode="wrap")
    def _omit_unset_cost(self, handler: Any) -> dict[str, Any]:
        return omit_unset(self, handler(self), ("cost_usd", "cost_usd_per_transition", "reused_prompt_share"))


def omit_unset(model: BaseModel, data: dict[str, Any], keys: Sequence[str]) -> dict[str, Any]:
    """``data`` (a model's dump) without those of ``keys`` the model was built without (an older file's)."""
    for key in keys:
        if key not in model.model_fields_set:
            data.pop(key, None)
    return data


class Failures(BaseModel):
    n: int
    examples: list[str | None]
    update_failures: int
    update_examples: list[str]


class MemoryActivity(BaseModel):
    """Memory-update counts; ``factorization_failures``: steps whose g failed (decided on normalised strings)."""

    critic_runs: int
    mismatches: int
    steps_with_rules_shown: int
    factorization_failures: int = 0

    @model_serializer(mode="wrap")
    def _omit_unset_failures(self, handler: Any) -> dict[str, Any]:  # summaries written before g failures counted
        return omit_unset(self, handler(self), ("factorization_failures",))


class PredictSummary(BaseModel):
    """The ``summary.json`` of a prediction run.

    ``cosine_similarity`` (only with an embedder) and ``summary_seconds`` (set by the runner) are left
    out of the dump when unset, as they are absent from the file then.
    """

    type: Literal["predict"] = "predict"
    config: dict[str, Any]
    method: str
    model: str
    env: str
    preset: str
    n: int
    exact_match: float
    token_f1_mean: float
    token_f1_micro: float
    macro_over_trajectories: MacroScores
    trajectory_em_in_order: list[TrajectoryEM]
    per_task_type: dict[str, Scores]
    cosine_similarity: float | None = None
    calibration: Calibration
    top1_retrieval: RetrievalAccuracy
    cost: PredictCost
    failures: Failures
    memory: MemoryActivity
    budget_hits: dict[str, int] = Field(default_factory=dict, description="prompts (or replies) that hit each budget")
    truncated_calls: int = Field(0, description="LLM replies cut at max_tokens (finish_reason length), predictions "
                                                "and memory updates")
    summary_seconds: float | None = None
    records: dict[str, RecordsMark] = Field(
        default_factory=dict, description="the record files this summary was computed from (count, bytes, SHA-256: "
                                          "what a reader verifies)")

    @model_serializer(mode="wrap")
    def _drop_unset_optionals(self, handler: Any) -> dict[str, Any]:
        data = handler(self)
        for key in ("cosine_similarity", "summary_seconds"):
            if data.get(key) is None:
                data.pop(key, None)
        return omit_unset(self, data, ("budget_hits", "records", "truncated_calls"))  # written before these were kept


class SweepRow(BaseModel):
    """One cell of a sweep: a method at (k_ME, k_MS) under one deployment order."""

    method: str
    k_episodic: int
    k_semantic: int
    order_seed: int
    n: int
    exact_match: float
    token_f1_mean: float
    seconds_per_transition: float | None


class SweepSummary(BaseModel):
    """The ``summary.json`` of a sweep folder: its rows and the rendered table."""

    type: Literal["sweep"] = "sweep"
    rows: list[SweepRow]
    table: str


def _block(records: Sequence[TransitionRecord]) -> Scores:
    n = len(records)
    return Scores(n=n, exact_match=sum(r.exact_match for r in records) / n if n else 0.0,
                  token_f1_mean=sum(r.token_f1 for r in records) / n if n else 0.0,
                  token_f1_micro=micro_f1((r.foresight.prediction, r.next_observation) for r in records))


def top1_retrieval_accuracy(records: Sequence[TransitionRecord]) -> RetrievalAccuracy:
    """Share of steps whose top-1 retrieved next observation equals the gold one (normalised)."""
    with_hits = [r for r in records if r.foresight.grounding.retrieved_next]
    hits = sum(normalize(r.foresight.grounding.retrieved_next[0]) == normalize(r.next_observation) for r in with_hits)
    return RetrievalAccuracy(n_retrieved=len(with_hits), accuracy=hits / len(with_hits) if with_hits else None,
                             accuracy_over_all=hits / len(records) if records else None)


def count_budget_hits(hits: Iterable[str]) -> dict[str, int]:
    """How many prompts or replies hit each budget (every name of :data:`BUDGETS`, 0 when never hit)."""
    counts = dict.fromkeys(BUDGETS, 0)
    for name in hits:
        counts[name] = counts.get(name, 0) + 1
    return counts


def _reused_share(usage: Sequence[Usage]) -> float | None:
    prompt = sum(u.prompt_tokens for u in usage)
    return sum(u.cached_prompt_tokens for u in usage) / prompt if prompt else None


def summarize(records: Sequence[TransitionRecord], run: dict[str, Any], embedder: Any = None) -> PredictSummary:
    """The summary of a prediction run.

    Args:
        records: the run's transition records, in deployment order.
        run: run metadata copied into the summary: ``config``, ``method``, ``model``, ``env``, ``preset``.
        embedder: when given, cosine similarity of predictions and golds is included.
    """
    n = len(records)
    by_traj: OrderedDict[str, list[TransitionRecord]] = OrderedDict()
    by_type: dict[str, list[TransitionRecord]] = defaultdict(list)
    for r in records:
        by_traj.setdefault(r.trajectory_id, []).append(r)
        by_type[r.task_type or "unknown"].append(r)
    traj_em = [sum(r.exact_match for r in rs) / len(rs) for rs in by_traj.values()]
    traj_f1 = [sum(r.token_f1 for r in rs) / len(rs) for rs in by_traj.values()]

    cosine = None
    if embedder is not None and records:
        cos = cosine_similarities(embedder, [r.foresight.prediction for r in records],
                                  [r.next_observation for r in records])
        cosine = sum(cos) / len(cos)

    confidences = [r.foresight.confidence for r in records]
    ems = [r.exact_match for r in records]
    f1s = [r.token_f1 for r in records]
    usage = [r.foresight.usage for r in records]
    total = [r.foresight.usage + r.update.usage for r in records]
    groundings = [r.foresight.grounding for r in records]
    retrieval = [g.retrieval_ms for g in groundings if g.retrieved_next or g.retrieval_ms > 0]
    whole = sum(total, Usage())
    cost_usd = whole.cost_usd  # an unknown price anywhere makes the total None
    return PredictSummary(
        **run,
        **_block(records).model_dump(),
        macro_over_trajectories=MacroScores(n_trajectories=len(by_traj), exact_match=safe_mean(traj_em),
                                            token_f1_mean=safe_mean(traj_f1)),
        trajectory_em_in_order=[TrajectoryEM(trajectory_id=t, exact_match=em)
                                for t, em in zip(by_traj, traj_em, strict=True)],
        per_task_type={t: _block(rs) for t, rs in sorted(by_type.items())},
        cosine_similarity=cosine,
        calibration=Calibration(
            n_with_confidence=sum(c is not None for c in confidences),
            sources=sorted({r.foresight.confidence_source for r in records}),
            retention=[RetentionPoint(**row) for row in retention_curve(confidences, ems, f1s)],
            ece_f1=ece_f1(confidences, f1s),
            f1_c_index=c_index(confidences, f1s),
            visible_fraction=sum(r.foresight.visible for r in records) / n if n else None),
        top1_retrieval=top1_retrieval_accuracy(records),
        cost=PredictCost(
            seconds_per_transition=safe_mean(u.latency_s for u in total),
            predict_seconds_per_transition=safe_mean(u.latency_s for u in usage),
            total_seconds=sum(u.latency_s for u in total),
            llm_calls_per_transition=safe_mean(u.llm_calls for u in total),
            predict_llm_calls_per_transition=safe_mean(u.llm_calls for u in usage),
            prompt_tokens_per_transition=safe_mean(u.prompt_tokens for u in total),
            completion_tokens_per_transition=safe_mean(u.completion_tokens for u in total),
            peak_prompt_tokens_per_call=max((u.prompt_tokens for u in usage), default=0),
            retrieval_ms_per_call=safe_mean(retrieval), cost_usd=cost_usd,
            cost_usd_per_transition=cost_usd / n if cost_usd is not None and n else None,
            reused_prompt_share=_reused_share(total)),
        failures=Failures(n=sum(r.foresight.failed for r in records),
                          examples=[r.foresight.failure for r in records if r.foresight.failed][:5],
                          update_failures=sum(bool(r.update.failures) for r in records),
                          update_examples=[f for r in records for f in r.update.failures][:5]),
        memory=MemoryActivity(critic_runs=sum(r.update.critic_ran for r in records),
                              mismatches=sum(bool(r.update.mismatch) for r in records),
                              steps_with_rules_shown=sum(bool(r.foresight.grounding.rule_keys) for r in records),
                              factorization_failures=sum(r.update.factorization_failed for r in records)),
        budget_hits=count_budget_hits(hit for r in records for hit in r.foresight.budget_hits),
        truncated_calls=whole.truncated_calls,
    )
