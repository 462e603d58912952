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
from collections.abc import Callable

from worldevolver.evals.datasets.tasksets import PlanningTask, replay_tasks, save_taskset
from worldevolver.evals.envs.alfworld import tasks as alfworld_tasks
from worldevolver.evals.envs.registry import get_spec
from worldevolver.evals.envs.scienceworld import tasks as scienceworld_tasks

# Which tasks each environment's planning set holds.
TASK_IDS: dict[str, Callable[[object], list[str]]] = {
    "alfworld": alfworld_tasks.taskset_ids,
    "scienceworld": scienceworld_tasks.taskset_ids,
}


def build(env_name: str) -> list[PlanningTask]:
    """Replay each task's expert plan, label difficulty over the set and write it."""
    spec = get_spec(env_name)
    # The builder's simulator: ScienceWorld's longest gold path is 763 steps, so a long step limit.
    with spec.make(**spec.builder_kwargs) as env:
        tasks = replay_tasks(env, spec.key, TASK_IDS[env_name](env), desc=spec.taskset)
    path = save_taskset(spec.taskset, tasks)
    failed = [t.id for t in tasks if not t.expert_won]
    print(
        f"{spec.taskset}: {len(tasks) - len(failed)}/{len(tasks)} expert plans won; "
        f"failed: {failed}; wrote {path}"
    )
    return tasks


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=tuple(TASK_IDS))
    args = parser.parse_args()
    t0 = time.perf_counter()
    for env_name in TASK_IDS:
        if args.only in (None, env_name):
            build(env_name)
    print(f"done in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
