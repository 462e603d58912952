"""ScienceWorld's planning task set: 3 test variations per task type (30 types, 90 tasks).

Variations are sampled with ``random.Random(42)`` per task in task-name order; the expert
plan is the simulator's gold action sequence without simplifications.
"""

from __future__ import annotations

import random
from typing import Any

SEED = 42
PER_TASK = 3


def taskset_ids(env: Any, per_task: int = PER_TASK, seed: int = SEED) -> list[str]:
    """``per_task`` test variations of every task, fixed by ``seed``.

    Args:
        env: a :class:`~worldevolver.evals.envs.scienceworld.env.ScienceWorldTextEnv`.
    """
    rng = random.Random(seed)
    ids = []
    for name in env.task_names():
        chosen = sorted(rng.sample(env.variations(name, "test"), per_task))
        ids.extend(f"{name}:{v}" for v in chosen)
    return ids
