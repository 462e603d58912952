"""Fixed planning task sets with a difficulty label from the expert plan length.

* ``alfworld_valid_unseen``: ALFWorld's 134 ``valid_unseen`` games (AgentBoard's
  out-of-distribution set); plan = the stored walkthrough.
* ``scienceworld_test90``: 3 test variations per ScienceWorld task type (30 types),
  sampled with ``random.Random(42)`` per task in task-name order; plan = the simulator's
  gold action sequence without simplifications.

Difficulty: ``"easy"`` if the plan length is at most the median plan length of its set,
else ``"hard"`` (:func:`label_difficulty`). Both sets are shipped precomputed in
``evals/data/*_tasks.json`` (made by ``scripts/build_tasksets.py``, which also replays
every expert plan and stores whether it won); ``compute_*`` rebuild them live.
"""

from __future__ import annotations

import json
import random
import statistics
from importlib import resources
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from worldevolver.evals.envs.alfworld_commands import task_type_from_path
from worldevolver.evals.envs.alfworld_data import AlfworldGames, resolve_games
from worldevolver.evals.envs.errors import UnknownTaskError

SCIENCEWORLD_SEED = 42
SCIENCEWORLD_PER_TASK = 3
TASKSET_FILES = {
    "alfworld_valid_unseen": "alfworld_valid_unseen_tasks.json",
    "scienceworld_test90": "scienceworld_test90_tasks.json",
}


class PlanningTask(BaseModel):
    """One task of a planning set."""

    model_config = ConfigDict(frozen=True)

    id: str = Field(description="the task id to pass to TextEnv.reset")
    env: str
    task_type: str
    goal: str | None = Field(None, description="None until filled from a reset")
    plan_length: int
    difficulty: str = Field(description="easy (plan length <= set median) or hard")
    expert_won: bool | None = Field(
        None, description="did replaying the expert plan win (None: not replayed)"
    )


def label_difficulty(lengths: list[int]) -> tuple[float, list[str]]:
    """(median, labels): ``easy`` where length <= median of ``lengths``, else ``hard``."""
    median = float(statistics.median(lengths)) if lengths else 0.0
    return median, ["easy" if n <= median else "hard" for n in lengths]


def label_tasks(env: str, rows: list[dict]) -> list[PlanningTask]:
    """Planning tasks from rows (id, task_type, plan_length, ...), labelled over the whole set."""
    _, labels = label_difficulty([r["plan_length"] for r in rows])
    return [PlanningTask(env=env, difficulty=lab, **r) for r, lab in zip(rows, labels, strict=True)]


def compute_alfworld_valid_unseen(games: AlfworldGames | None = None) -> list[PlanningTask]:
    """The 134 ``valid_unseen`` games, plan lengths read from the stored walkthroughs."""
    games = games or resolve_games()
    rows = []
    for tid in games.task_ids("valid_unseen"):
        walkthrough = json.loads(games.game_file(tid).read_text()).get("walkthrough") or []
        rows.append({"id": tid, "task_type": task_type_from_path(tid), "plan_length": len(walkthrough)})
    return label_tasks("alfworld", rows)


def scienceworld_test_ids(
    env: object, per_task: int = SCIENCEWORLD_PER_TASK, seed: int = SCIENCEWORLD_SEED
) -> list[str]:
    """``per_task`` test variations of every task, fixed by ``seed``.

    Args:
        env: a :class:`~worldevolver.evals.envs.scienceworld_env.ScienceWorldTextEnv`.
    """
    rng = random.Random(seed)
    ids = []
    for name in env.task_names():  # type: ignore[attr-defined]
        chosen = sorted(rng.sample(env.variations(name, "test"), per_task))  # type: ignore[attr-defined]
        ids.extend(f"{name}:{v}" for v in chosen)
    return ids


def compute_scienceworld_test90(env: object, ids: list[str] | None = None) -> list[PlanningTask]:
    """Reset each variation once (gold path on) to get goal and plan length; no replay."""
    rows = []
    for tid in ids or scienceworld_test_ids(env):
        start = env.reset(tid)  # type: ignore[attr-defined]
        rows.append(
            {
                "id": tid,
                "task_type": start.task_type,
                "goal": start.goal,
                "plan_length": len(env.expert_plan()),
            }  # type: ignore[attr-defined]
        )
    return label_tasks("scienceworld", rows)


def _data_path(name: str) -> Path:
    if name not in TASKSET_FILES:
        raise UnknownTaskError(f"unknown task set {name!r}; known: {', '.join(TASKSET_FILES)}")
    return Path(str(resources.files("worldevolver.evals").joinpath("data", TASKSET_FILES[name])))


def load_taskset(name: str) -> list[PlanningTask]:
    """A shipped task set: ``"alfworld_valid_unseen"`` or ``"scienceworld_test90"``."""
    data = json.loads(_data_path(name).read_text())
    return [PlanningTask(**row) for row in data["tasks"]]


def save_taskset(name: str, tasks: list[PlanningTask], path: Path | None = None) -> Path:
    """Write a task set (with its median threshold) as shipped JSON."""
    path = path or _data_path(name)
    median, _ = label_difficulty([t.plan_length for t in tasks])
    payload = {
        "name": name,
        "difficulty_rule": f"easy if plan_length <= median ({median}) of this set, else hard",
        "median_plan_length": median,
        "tasks": [t.model_dump() for t in tasks],
    }
    path.write_text(json.dumps(payload, indent=1) + "\n")
    return path
