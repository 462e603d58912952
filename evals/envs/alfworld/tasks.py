"""ALFWorld's planning task set: the 134 ``valid_unseen`` games (AgentBoard's out-of-distribution set).

The expert plan is the stored walkthrough; :func:`compute_valid_unseen` rebuilds the set from
the game files alone (no simulator, no replay).
"""

from __future__ import annotations

import json
from typing import Any

from worldevolver.evals.datasets.tasksets import PlanningTask, label_tasks
from worldevolver.evals.envs.alfworld.commands import task_type_from_path
from worldevolver.evals.envs.alfworld.data import AlfworldGames, resolve_games

TASKSET_SPLIT = "valid_unseen"


def taskset_ids(env: Any) -> list[str]:
    """The task ids of the planning set (the split's games, sorted)."""
    return env.list_tasks(TASKSET_SPLIT)


def compute_valid_unseen(games: AlfworldGames | None = None) -> list[PlanningTask]:
    """The ``valid_unseen`` games, plan lengths read from the stored walkthroughs."""
    games = games or resolve_games()
    rows = []
    for tid in games.task_ids(TASKSET_SPLIT):
        walkthrough = json.loads(games.game_file(tid).read_text()).get("walkthrough") or []
        rows.append({"id": tid, "task_type": task_type_from_path(tid), "plan_length": len(walkthrough)})
    return label_tasks("alfworld", rows)
