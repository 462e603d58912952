"""The samples of a prediction run's inspect log: one per transition
(see :mod:`~worldevolver.evals.export.inspect_log`).

* ``input``: the prompt as sent, the recorded call's messages (system, demos, retrieved cards,
  rules, query), when the run recorded its calls (``--cache-mode record``, or a replay of such a
  store; :mod:`~worldevolver.evals.export.inspect_prompts`): ``input_source`` says ``recorded
  call`` and ``prompt_key`` names the call in the store. Otherwise the world model's query rebuilt
  from the run's transition set (goal, the ``h`` past turns the run showed, the current
  observation, the action; ``input_source`` ``data``), or the action alone when the data file is
  gone or changed (``record``). The rebuilt query is in the metadata (``query``) either way.
* ``target``: the gold next observation; ``output``: the prediction (with its token usage).
* ``scores``: ``exact_match`` (1/0), ``token_f1`` and, with an embedder, ``cosine``, rounded to 4
  digits for the viewer's chips, each with an explanation (the F1's overlap counts; the exact
  value in the score's metadata).
* ``metadata``: q (``confidence``), ``mean_logprob``, its source, ``visible``, the trajectory and
  step, the top retrieved transition's id and next observation, the rule keys shown and the
  ``rules_shown`` themselves (text, evidence, support and contradiction counts as the run's final
  ``semantic.json`` holds them: the evidence at the end of the run, not at that step), the memory
  update (mismatch, critic ran, failures), and the prediction's and update's usage.
"""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Any

from worldevolver.evals.assembly.build import make_embedder
from worldevolver.evals.datasets.names import resolve_data
from worldevolver.evals.datasets.word2world import TransitionStep, Word2WorldError, load_word2world
from worldevolver.evals.export.inspect_events import model_event
from worldevolver.evals.export.inspect_prompts import PromptMatcher, chat_messages, prediction_scores, recorded_prompts
from worldevolver.evals.runs.records import TRANSITIONS, TransitionRecord, read_jsonl
from worldevolver.evals.scoring.metrics import cosine_similarities
from worldevolver.evals.scoring.summary import PredictSummary
from worldevolver.memory.semantic import SemanticMemory
from worldevolver.memory.store import MemoryFileError


def query_text(step: TransitionStep, history_turns: int = 0) -> str:
    """The world model's query as text: goal, the last ``history_turns`` turns, observation, action."""
    lines = [f"Goal: {step.goal}"] if step.goal else []
    for turn in step.history[-history_turns:] if history_turns > 0 else []:
        lines += [f"Past observation: {turn.observation}", f"Past action: {turn.action}"]
    lines += [f"Current observation: {step.observation}", f"Action: {step.action}"]
    return "\n\n".join(lines)


def _steps(data: str) -> dict[tuple[str, int], TransitionStep]:
    try:
        return {(s.trajectory_id, s.step): s for s in load_word2world(resolve_data(data)).steps()}
    except (Word2WorldError, OSError, ValueError):
        return {}


def _rules(folder: Path) -> dict[str, dict[str, Any]]:
    path = folder / "semantic.json"
    if not path.is_file():
        return {}
    try:
        memory = SemanticMemory.load(path)
    except (MemoryFileError, ValueError, OSError):
        return {}
    return {r.key: {"key": r.key, "text": r.text, "evidence": r.evidence, "n_support": r.n_support,
                    "n_contradict": r.n_contradict, "shown": r.visible} for r in memory.rules}


def _usage(usage: Any) -> dict[str, Any]:
    return usage.model_dump(mode="json")


def prediction_samples(log: Any, folder: Path, summary: PredictSummary, *, at: datetime,
                       cosine: bool = True) -> list[Any]:
    """The ``EvalSample`` of every transition the run's summary counts (``log``: ``inspect_ai.log``; ``at``: the
    events' time)."""
    from inspect_ai.model import ChatMessageAssistant, ChatMessageUser, ModelOutput, ModelUsage

    records: list[TransitionRecord] = read_jsonl(folder / TRANSITIONS)[0][: summary.n]
    config = summary.config
    steps = _steps(str(config.get("data", "")))
    rules = _rules(folder)
    prompts = PromptMatcher(recorded_prompts(config), summary.model, config.get("api_base"))
    cosines: list[float | None] = [None] * len(records)
    embedder = make_embedder(config.get("embedder"), api_base=config.get("embedder_api_base")) if cosine else None
    if embedder is not None and records:
        cosines = list(cosine_similarities(embedder, [r.foresight.prediction for r in records],
                                           [r.next_observation for r in records]))
    samples = []
    for record, cos in zip(records, cosines, strict=True):
        fs, update = record.foresight, record.update
        grounding = fs.grounding
        step = steps.get((record.trajectory_id, record.step))
        known = step is not None and step.action == record.action
        text = query_text(step, int(config.get("history_turns", 0) or 0)) if known else f"Action: {record.action}"
        sent = prompts.find([record.action, step.observation if known else None],
                            "" if fs.failed else fs.prediction, fs.usage.prompt_keys)
        prompt = chat_messages(sent) if sent else [ChatMessageUser(content=text, source="input")]
        output = ModelOutput.from_content(summary.model, fs.prediction,
                                          error=fs.failure if fs.failed else None)
        tokens = ModelUsage(input_tokens=fs.usage.prompt_tokens, output_tokens=fs.usage.completion_tokens,
                            total_tokens=fs.usage.prompt_tokens + fs.usage.completion_tokens)
        output.usage = tokens
        metadata = {
            "confidence": fs.confidence, "mean_logprob": fs.mean_logprob,
            "confidence_source": fs.confidence_source, "visible": fs.visible,
            "trajectory_id": record.trajectory_id, "step": record.step, "task_type": record.task_type,
            "input_source": "recorded call" if sent else "data" if known else "record", "query": text,
            "prompt_key": sent.key if sent else None,
            "retrieved": grounding.retrieved, "retrieved_next": grounding.retrieved_next,
            "rule_keys": grounding.rule_keys,
            "rules_shown": [rules.get(k, {"key": k, "text": None}) for k in grounding.rule_keys],
            "mismatch": update.mismatch, "critic_ran": update.critic_ran, "failed": fs.failed,
            "failure": fs.failure, "update_failures": update.failures,
            "retrieval_ms": grounding.retrieval_ms, "usage": _usage(fs.usage),
            "update_usage": _usage(update.usage), "extra": fs.extra}
        samples.append(log.EvalSample(
            id=record.index + 1, epoch=1, input=prompt, target=record.next_observation,
            messages=[*prompt, ChatMessageAssistant(content=fs.prediction, model=summary.model,
                                                    source="generate")],
            output=output, scores=prediction_scores(record, cos, config.get("embedder")), metadata=metadata,
            model_usage={summary.model: tokens},
            total_time=fs.usage.latency_s + update.usage.latency_s, working_time=fs.usage.latency_s,
            events=[model_event(summary.model, prompt, output, at, fs.usage.latency_s,
                                {"confidence": fs.confidence, "visible": fs.visible})]))
    return samples
