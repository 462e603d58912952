"""Summaries of prediction runs, computed only from their transition records (so they can be recomputed)."""

from __future__ import annotations

from collections import OrderedDict, defaultdict
from collections.abc import Sequence
from typing import Any

from worldevolver.evals.metrics import c_index, cosine_similarities, ece_f1, micro_f1, retention_curve, safe_mean
from worldevolver.evals.records import TransitionRecord
from worldevolver.text import normalize


def _block(records: Sequence[TransitionRecord]) -> dict[str, Any]:
    n = len(records)
    return {
        "n": n,
        "exact_match": sum(r.exact_match for r in records) / n if n else 0.0,
        "token_f1_mean": sum(r.token_f1 for r in records) / n if n else 0.0,
        "token_f1_micro": micro_f1((r.prediction, r.gold) for r in records),
    }


def top1_retrieval_accuracy(records: Sequence[TransitionRecord]) -> dict[str, Any]:
    """Share of steps whose top-1 retrieved next observation equals the gold one (normalised)."""
    with_hits = [r for r in records if r.retrieved_next]
    hits = sum(normalize(r.retrieved_next[0]) == normalize(r.gold) for r in with_hits)
    return {"n_retrieved": len(with_hits), "accuracy": hits / len(with_hits) if with_hits else None,
            "accuracy_over_all": hits / len(records) if records else None}


def summarize(records: Sequence[TransitionRecord], run: dict[str, Any] | None = None,
              embedder: Any = None) -> dict[str, Any]:
    """The ``summary.json`` of a prediction run.

    Args:
        records: the run's transition records, in deployment order.
        run: run metadata (method, model, data, settings) copied into the summary.
        embedder: when given, cosine similarity of predictions and golds is included.
    """
    summary: dict[str, Any] = {"type": "predict", **(run or {})}
    summary.update(_block(records))
    n = len(records)

    by_traj: OrderedDict[str, list[TransitionRecord]] = OrderedDict()
    by_type: dict[str, list[TransitionRecord]] = defaultdict(list)
    for r in records:
        by_traj.setdefault(r.trajectory_id, []).append(r)
        by_type[r.task_type or "unknown"].append(r)
    traj_em = [sum(r.exact_match for r in rs) / len(rs) for rs in by_traj.values()]
    traj_f1 = [sum(r.token_f1 for r in rs) / len(rs) for rs in by_traj.values()]
    summary["macro_over_trajectories"] = {"n_trajectories": len(by_traj), "exact_match": safe_mean(traj_em),
                                          "token_f1_mean": safe_mean(traj_f1)}
    summary["trajectory_em_in_order"] = [{"trajectory_id": t, "exact_match": em}
                                         for t, em in zip(by_traj, traj_em, strict=True)]
    summary["per_task_type"] = {t: _block(rs) for t, rs in sorted(by_type.items())}

    if embedder is not None and records:
        cos = cosine_similarities(embedder, [r.prediction for r in records], [r.gold for r in records])
        summary["cosine_similarity"] = sum(cos) / len(cos)

    confidences = [r.confidence for r in records]
    ems = [r.exact_match for r in records]
    f1s = [r.token_f1 for r in records]
    summary["calibration"] = {
        "n_with_confidence": sum(c is not None for c in confidences),
        "sources": sorted({r.confidence_source for r in records}),
        "retention": retention_curve(confidences, ems, f1s),
        "ece_f1": ece_f1(confidences, f1s),
        "f1_c_index": c_index(confidences, f1s),
        "visible_fraction": sum(r.visible for r in records) / n if n else None,
    }
    summary["top1_retrieval"] = top1_retrieval_accuracy(records)

    seconds = [r.latency_s + r.update_latency_s for r in records]
    calls = [r.llm_calls + r.update_llm_calls for r in records]
    retrieval = [r.retrieval_ms for r in records if r.retrieved_next or r.retrieval_ms > 0]
    summary["cost"] = {
        "seconds_per_transition": safe_mean(seconds),
        "predict_seconds_per_transition": safe_mean(r.latency_s for r in records),
        "total_seconds": sum(seconds),
        "llm_calls_per_transition": safe_mean(calls),
        "predict_llm_calls_per_transition": safe_mean(r.llm_calls for r in records),
        "prompt_tokens_per_transition": safe_mean(r.prompt_tokens + r.update_prompt_tokens for r in records),
        "completion_tokens_per_transition": safe_mean(
            r.completion_tokens + r.update_completion_tokens for r in records),
        "peak_prompt_tokens_per_call": max((r.prompt_tokens for r in records), default=0),
        "retrieval_ms_per_call": safe_mean(retrieval),
    }
    summary["failures"] = {"n": sum(r.failed for r in records),
                           "examples": [r.failure for r in records if r.failed][:5],
                           "update_failures": sum(bool(r.update_failures) for r in records),
                           "update_examples": [f for r in records for f in r.update_failures][:5]}
    summary["memory"] = {"critic_runs": sum(r.critic_ran for r in records),
                         "mismatches": sum(bool(r.mismatch) for r in records),
                         "steps_with_rules_shown": sum(bool(r.rule_keys) for r in records)}
    return summary
