"""Planning metrics as pure functions of trial tables and step tables.

A *trial table* is a sequence of rows (mappings or pydantic records) with at least
``task_id``, ``trial`` (0-based), ``won`` and ``progress``; optional ``task_type`` and
``difficulty`` for the breakdowns. A *step table* has the fields of
:class:`~worldevolver.programs.planning.StepRecord`. Every rate is a fraction in [0, 1],
and every task-level rate weighs tasks equally.

* success rate = best-of-L: a task counts once any of its first L trials won;
* success@1: the first trial (trial 0) won;
* progress rate (AgentBoard style): per task the max progress over its trials, averaged;
  ScienceWorld progress = score / 100, ALFWorld progress = the env layer's binary score
  (1 once won), so ALFWorld progress equals success;
* grounding: among agent actions (``check valid actions`` excluded), the fraction the
  environment accepted: executed, not answered ``Nothing happens.`` /
  ``No known action matches that input.`` (nor ScienceWorld's ``Unknown action.`` /
  ``Ambiguous request``), and — where the admissible list is exhaustive
  (ALFWorld; ``strict_admissible``) — in the admissible list; a failed (unparsable) step counts as not accepted;
* action-change rate: among steps where foresight was shown, the fraction with a1 ≠ a0.
"""

from __future__ import annotations

import random
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from typing import Any


def _get(row: Any, key: str, default: Any = None) -> Any:
    if isinstance(row, Mapping):
        return row.get(key, default)
    return getattr(row, key, default)


def by_task(trials: Iterable[Any]) -> dict[str, list[Any]]:
    """Rows grouped by task id, each group sorted by trial index (first-seen task order)."""
    groups: dict[str, list[Any]] = defaultdict(list)
    for row in trials:
        groups[str(_get(row, "task_id"))].append(row)
    return {task: sorted(rows, key=lambda r: int(_get(r, "trial", 0))) for task, rows in groups.items()}


def task_successes(trials: Iterable[Any], max_trials: int | None = None) -> dict[str, float]:
    """Per task: 1.0 if any of its trials with index < ``max_trials`` won, else 0.0."""
    out = {}
    for task, rows in by_task(trials).items():
        kept = [r for r in rows if max_trials is None or int(_get(r, "trial", 0)) < max_trials]
        out[task] = 1.0 if any(bool(_get(r, "won")) for r in kept) else 0.0
    return out


def _mean(values: Sequence[float]) -> float:
    return float(sum(values) / len(values)) if values else 0.0


def success_best_of_l(trials: Iterable[Any], max_trials: int | None = None) -> float:
    """Best-of-L success rate over tasks (L = ``max_trials``, default all trials)."""
    return _mean(list(task_successes(trials, max_trials).values()))


def success_at_1(trials: Iterable[Any]) -> float:
    """Fraction of tasks whose first trial (trial 0) won."""
    return success_best_of_l(trials, 1)


def best_of_l_curve(trials: Iterable[Any], max_l: int = 5) -> list[float]:
    """Cumulative best-of-L success for L = 1..``max_l``."""
    rows = list(trials)
    return [success_best_of_l(rows, n) for n in range(1, max_l + 1)]


def task_progress(trials: Iterable[Any]) -> dict[str, float]:
    """Per task: the max progress across its trials (a won trial counts as 1)."""
    return {task: max(1.0 if _get(r, "won") else float(_get(r, "progress", 0.0) or 0.0) for r in rows)
            for task, rows in by_task(trials).items()}


def progress_max(trials: Iterable[Any]) -> float:
    """AgentBoard-style progress rate: mean over tasks of the max progress across trials."""
    return _mean(list(task_progress(trials).values()))


def bootstrap_ci(values: Sequence[float], n_resamples: int = 10_000, seed: int = 0,
                 confidence: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean of task-level ``values`` (seeded)."""
    if not values:
        return 0.0, 0.0
    rng = random.Random(seed)
    n = len(values)
    means = sorted(sum(values[rng.randrange(n)] for _ in range(n)) / n for _ in range(n_resamples))
    lo_index = int((1.0 - confidence) / 2.0 * n_resamples)
    hi_index = min(n_resamples - 1, int((1.0 + confidence) / 2.0 * n_resamples) - 1)
    return float(means[lo_index]), float(means[hi_index])


def success_ci(trials: Iterable[Any], n_resamples: int = 10_000, seed: int = 0) -> tuple[float, float]:
    """95% task-level bootstrap CI of the best-of-L success rate."""
    return bootstrap_ci(list(task_successes(trials).values()), n_resamples, seed)


def step_accepted(step: Any, strict_admissible: bool = True) -> bool:
    """Whether the environment accepted one agent action (see module docstring)."""
    if _get(step, "failed") and not _get(step, "final_action"):
        return False
    if _get(step, "rejected"):
        return False
    return bool(_get(step, "admissible")) or not strict_admissible


def grounding(steps: Iterable[Any], strict_admissible: bool = True) -> float:
    """Fraction of agent actions the environment accepted (``check valid actions`` excluded)."""
    rows = [s for s in steps if not _get(s, "special")]
    return _mean([1.0 if step_accepted(s, strict_admissible) else 0.0 for s in rows])


def action_change_rate(steps: Iterable[Any]) -> float:
    """Among steps where foresight was shown, the fraction whose final action differs from the draft."""
    exposed = [s for s in steps if _get(s, "exposed")]
    return _mean([1.0 if _get(s, "action_changed") else 0.0 for s in exposed])


def exposure_rate(steps: Iterable[Any]) -> float:
    """Fraction of steps on which foresight was shown."""
    rows = list(steps)
    return _mean([1.0 if _get(s, "exposed") else 0.0 for s in rows])


def overhead(steps: Iterable[Any]) -> dict[str, float]:
    """Cost per agent step: WM invocations, WM-side and total LLM calls, retrieval ms, peak WM prompt tokens."""
    rows = list(steps)
    n = len(rows)
    retrieval_calls = sum(int(_get(s, "retrieval_calls", 0) or 0) for s in rows)
    return {
        "agent_steps": float(n),
        "wm_invocations_per_step": sum(int(_get(s, "wm_invocations", 0) or 0) for s in rows) / n if n else 0.0,
        "wm_llm_calls_per_step": sum(int(_get(s, "wm_llm_calls", 0) or 0) for s in rows) / n if n else 0.0,
        "agent_llm_calls_per_step": sum(int(_get(s, "agent_llm_calls", 0) or 0) for s in rows) / n if n else 0.0,
        "llm_calls_per_step": sum(int(_get(s, "llm_calls", 0) or 0) for s in rows) / n if n else 0.0,
        "retrieval_ms_per_call": (sum(float(_get(s, "retrieval_ms", 0.0) or 0.0) for s in rows) / retrieval_calls
                                  if retrieval_calls else 0.0),
        "peak_wm_prompt_tokens": float(max((int(_get(s, "wm_peak_prompt_tokens", 0) or 0) for s in rows),
                                           default=0)),
        "latency_s_per_step": sum(float(_get(s, "latency_s", 0.0) or 0.0) for s in rows) / n if n else 0.0,
    }


def breakdown(trials: Iterable[Any], key: str) -> dict[str, dict[str, float]]:
    """Success rate, success@1, progress rate and task count per value of ``key`` (task_type, difficulty)."""
    groups: dict[str, list[Any]] = defaultdict(list)
    for row in trials:
        groups[str(_get(row, key, ""))].append(row)
    return {name: {"n_tasks": float(len(by_task(rows))), "success_rate": success_best_of_l(rows),
                   "success_at_1": success_at_1(rows), "progress_rate": progress_max(rows)}
            for name, rows in sorted(groups.items())}
