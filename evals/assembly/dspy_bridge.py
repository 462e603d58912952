"""The project in DSPy's own terms: ``dspy.Example``s from transition files, metrics in DSPy's form,
a world model as a keyword-argument ``dspy.Module``, and ``dspy.Evaluate`` with the project's table.

* :func:`examples_from_transitions` turns any Word2World file (or a shipped set, optionally a
  slice of its trajectories, ``alfworld-small[:15]``) into examples whose inputs are the
  world-model signature's names (``task_goal``, ``observation``, ``action``) plus the query's
  bookkeeping (``history``, ``task_type``, ``trajectory_id``, ``step``); the label is
  ``next_observation``.
* Metrics take ``(example, prediction, trace=None)``: :func:`exact_match`, :func:`token_f1`,
  :func:`cosine_metric` (an embedder's cosine) and :func:`bootstrap_metric`, the trace-aware
  variant (a float score without a trace, a pass/fail bool while an optimizer bootstraps).
  :func:`gepa_metric` adds GEPA's textual feedback.
* :class:`WorldModelStudent` wraps a world-model program so that optimizers can call it with an
  example's inputs; its only parameters are the wrapped program's predictors, so its DSPy JSON
  state (``save``/``load``) is the world model's compiled prompt: demos and instructions.
* :func:`evaluate` runs ``dspy.Evaluate`` and renders the result as the project's prediction
  table (EM, F1, prompt tokens and seconds per transition).
* Compiled state files (:func:`write_state`, :func:`read_state`, :func:`load_compiled`, which loads
  a shared program file by whitelist) live in :mod:`worldevolver.evals.assembly.compiled_state`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import dspy
from pydantic import BaseModel

from worldevolver.evals.assembly.compiled_state import (  # noqa: F401  (the bridge's compiled-state API)
    STATE_KEY,
    checked_state,
    compiled_report,
    load_compiled,
    read_state,
    read_state_meta,
    write_state,
)
from worldevolver.evals.datasets.names import load_trajectories
from worldevolver.evals.datasets.word2world import Trajectory
from worldevolver.evals.scoring.metrics import exact_match as _exact_match
from worldevolver.programs.base import Query, WorldModelProgram
from worldevolver.text import token_f1 as _token_f1

INPUT_KEYS = ("task_goal", "observation", "action", "history", "task_type", "trajectory_id", "step")
LABEL = "next_observation"
Metric = Callable[..., Any]


def examples_from_trajectories(trajectories: Sequence[Trajectory], limit: int | None = None,
                               env: str = "") -> list[dspy.Example]:
    """One ``dspy.Example`` per transition, in file order (inputs marked; label ``next_observation``).

    ``env`` is the environment the file comes from (the goal's form when a record names none).
    """
    examples: list[dspy.Example] = []
    for trajectory in trajectories:
        for step in trajectory.steps(env):
            if limit is not None and len(examples) >= limit:
                return examples
            examples.append(dspy.Example(
                task_goal=step.goal, observation=step.observation, action=step.action,
                history=[(t.observation, t.action) for t in step.history], task_type=step.task_type,
                trajectory_id=step.trajectory_id, step=step.step, next_observation=step.next_observation,
            ).with_inputs(*INPUT_KEYS))
    return examples


def examples_from_transitions(data: str, limit: int | None = None, env: str = "") -> list[dspy.Example]:
    """``dspy.Example``s of a transition file or shipped set (``[a:b]`` selects trajectories)."""
    return examples_from_trajectories(load_trajectories(data), limit, env)


def query_from_inputs(inputs: dict[str, Any]) -> Query:
    """The :class:`Query` of an example's inputs."""
    return Query(goal=str(inputs.get("task_goal") or ""), observation=str(inputs["observation"]),
                 action=str(inputs["action"]), history=[tuple(h) for h in inputs.get("history") or []],
                 task_type=str(inputs.get("task_type") or ""), trajectory_id=str(inputs.get("trajectory_id") or ""),
                 step=int(inputs.get("step") or 0))


# ---- metrics -----------------------------------------------------------------------------------------------------


def _texts(example: Any, prediction: Any) -> tuple[str, str]:
    predicted = prediction.get(LABEL) if hasattr(prediction, "get") else getattr(prediction, LABEL, "")
    return str(predicted or ""), str(example[LABEL])


def exact_match(example: Any, prediction: Any, trace: Any = None) -> bool:
    """DSPy metric: normalised exact match of the predicted and the real next observation."""
    return _exact_match(*_texts(example, prediction))


def token_f1(example: Any, prediction: Any, trace: Any = None) -> float:
    """DSPy metric: token F1 of the predicted and the real next observation."""
    return _token_f1(*_texts(example, prediction))


def cosine_metric(embedder: Any) -> Metric:
    """A DSPy metric: cosine similarity of the two texts under ``embedder`` (``embed(list) -> vectors``)."""
    from worldevolver.evals.scoring.metrics import cosine_similarities

    def cosine(example: Any, prediction: Any, trace: Any = None) -> float:
        predicted, gold = _texts(example, prediction)
        return float(cosine_similarities(embedder, [predicted], [gold])[0])

    return cosine


def bootstrap_metric(threshold: float = 1.0) -> Metric:
    """Trace-aware token F1: the score without a trace; ``F1 >= threshold`` while bootstrapping demos.

    ``threshold=1.0`` keeps only demos the teacher got exactly right (token-wise); a lower value
    admits near misses, which a small base model needs to bootstrap anything at all.
    """
    def f1_or_pass(example: Any, prediction: Any, trace: Any = None) -> float | bool:
        score = token_f1(example, prediction)
        return score if trace is None else score >= threshold

    f1_or_pass.__name__ = f"token_f1_pass_{threshold:g}"
    return f1_or_pass


def gepa_metric(gold: Any, pred: Any, trace: Any = None, pred_name: Any = None, pred_trace: Any = None) -> Any:
    """GEPA's metric: token F1 with feedback naming the real next observation."""
    score = token_f1(gold, pred)
    predicted, expected = _texts(gold, pred)
    feedback = (f"Token F1 {score:.2f}. The environment printed: {expected!r}; the prediction was: {predicted!r}. "
                "Predict the environment's exact wording.")
    return dspy.Prediction(score=score, feedback=feedback)


METRICS: dict[str, Metric] = {"exact_match": exact_match, "token_f1": token_f1}


def metric_by_name(name: str, embedder: Any = None, threshold: float = 1.0) -> Metric:
    """``exact_match``, ``token_f1``, ``cosine`` (needs ``embedder``) or ``bootstrap`` (trace-aware F1)."""
    if name == "cosine":
        if embedder is None:
            raise ValueError("the cosine metric needs an embedder (--embedder minilm)")
        return cosine_metric(embedder)
    if name == "bootstrap":
        return bootstrap_metric(threshold)
    if name not in METRICS:
        raise KeyError(f"unknown metric {name!r}; choose one of exact_match, token_f1, cosine, bootstrap")
    return METRICS[name]


# ---- the world model as an optimizable module --------------------------------------------------------------------


class WorldModelStudent(dspy.Module):
    """A world-model program callable with an example's inputs, returning ``next_observation``.

    The world model is not updated: what an optimizer compiles here is the prompt (demos,
    instructions), on the memory the program holds (empty for a fresh one).
    """

    def __init__(self, world_model: WorldModelProgram):
        super().__init__()
        self.world_model = world_model

    def forward(self, **inputs: Any) -> dspy.Prediction:
        foresight = self.world_model(query_from_inputs(inputs))
        return dspy.Prediction(next_observation=foresight.prediction, confidence=foresight.confidence,
                               failed=foresight.failed, usage=foresight.usage)


class EvaluationRow(BaseModel):
    """One evaluated program: the project's prediction-table columns."""

    name: str
    n: int
    exact_match: float
    token_f1: float
    score: float
    prompt_tokens_per_transition: float
    seconds_per_transition: float
    failures: int


def evaluate(program: dspy.Module, examples: Sequence[dspy.Example], *, name: str = "program",
             metric: Metric = token_f1, progress: bool = False) -> EvaluationRow:
    """``dspy.Evaluate`` over ``examples`` (one thread, in order), summarised as one table row."""
    start = time.perf_counter()
    result = dspy.Evaluate(devset=list(examples), metric=metric, num_threads=1, display_progress=progress,
                           display_table=False, provide_traceback=False)(program)
    wall = time.perf_counter() - start
    pairs = [(ex, pred) for ex, pred, _ in result.results]
    n = max(1, len(pairs))
    score = sum(float(s) for _, _, s in result.results) / n  # Evaluate's own score is rounded
    prompt = sum(getattr(p, "usage", None).prompt_tokens for _, p in pairs if getattr(p, "usage", None) is not None)
    return EvaluationRow(name=name, n=len(pairs), exact_match=sum(exact_match(e, p) for e, p in pairs) / n,
                         token_f1=sum(token_f1(e, p) for e, p in pairs) / n, score=score,
                         prompt_tokens_per_transition=prompt / n, seconds_per_transition=wall / n,
                         failures=sum(bool(getattr(p, "failed", False)) for _, p in pairs))


def evaluation_table(rows: Sequence[EvaluationRow]) -> str:
    """The rows as the project's markdown table (percentages for EM, F1 and the metric's score)."""
    lines = ["| program | n | EM | F1 | metric | prompt tok/tr | s/transition | failures |", "|" + "---|" * 8]
    for r in rows:
        lines.append(f"| {r.name} | {r.n} | {100 * r.exact_match:.1f} | {100 * r.token_f1:.1f} | {100 * r.score:.1f} "
                     f"| {r.prompt_tokens_per_transition:.0f} | {r.seconds_per_transition:.2f} | {r.failures} |")
    return "\n".join(lines)


def gepa_feedback(metric: Metric) -> Metric:
    """GEPA's form of a plain metric: its score, with the expected value as feedback."""
    def with_feedback(gold: Any, pred: Any, trace: Any = None, pred_name: Any = None, pred_trace: Any = None) -> Any:
        score = float(metric(gold, pred))
        return dspy.Prediction(score=score, feedback=f"Score {score:.2f}; expected: {dict(gold.labels())!r}.")

    return with_feedback
