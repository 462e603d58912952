#!/usr/bin/env python
"""Build the shipped planning task sets, replaying every expert plan.

Writes ``evals/data/alfworld_valid_unseen_tasks.json`` (134 games, walkthrough expert)
and ``evals/data/scienceworld_test90_tasks.json`` (90 test variations, gold paths, no
simplifications), and prints the expert success counts.

Usage: python scripts/build_tasksets.py [--only alfworld|scienceworld]
"""

from __future__ import annotations

import argparse
import time

from tqdm import tqdm

from worldevolver.evals.datasets.tasksets import (
    PlanningTask,
    label_tasks,
    save_taskset,
    scienceworld_test_ids,
)
from worldevolver.evals.envs.expert import replay_expert
from worldevolver.evals.envs.registry import get_env


def build(env_name: str, set_name: str, ids_of) -> list[PlanningTask]:
    """Replay each task's expert plan and label difficulty over the set."""
    # ScienceWorld: the longest gold path (inclined-plane-friction-named-surfaces) is 763 steps.
    kwargs = {"step_limit": 2000} if env_name == "scienceworld" else {}
    with get_env(env_name, **kwargs) as env:
        rows = []
        for tid in tqdm(ids_of(env), desc=set_name):
            rep = replay_expert(env, tid)
            goal = rep.goal if env_name == "scienceworld" else rep.goal or None
            rows.append(
                {
                    "id": tid,
                    "task_type": rep.task_type,
                    "goal": goal,
                    "plan_length": rep.plan_length,
                    "expert_won": rep.won,
                }
            )
    tasks = label_tasks(env_name, rows)
    path = save_taskset(set_name, tasks)
    failed = [t.id for t in tasks if not t.expert_won]
    print(
        f"{set_name}: {len(tasks) - len(failed)}/{len(tasks)} expert plans won; "
        f"failed: {failed}; wrote {path}"
    )
    return tasks


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=("alfworld", "scienceworld"))
    args = parser.parse_args()
    t0 = time.perf_counter()
    if args.only in (None, "alfworld"):
        build("alfworld", "alfworld_valid_unseen", lambda env: env.list_tasks("valid_unseen"))
    if args.only in (None, "scienceworld"):
        build("scienceworld", "scienceworld_test90", scienceworld_test_ids)
    print(f"done in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
