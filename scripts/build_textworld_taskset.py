#!/usr/bin/env python
"""Build the TextWorld planning task set ``evals/data/textworld_test30_tasks.json``.

The set is the first 6 ``test`` games of each quest length 3..7 (in seed order) whose
walkthrough wins when replayed through :class:`TextWorldEnv`; a game whose walkthrough does
not win (TextWorld sometimes names two objects so that the parser asks "Which do you mean,
the chest or the cuboid chest?") is skipped and reported. Difficulty: ``easy`` if the
walkthrough length is at most the set's median, else ``hard``.

Usage: python scripts/build_textworld_taskset.py [--per-length 6] [--out PATH]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from worldevolver.evals.datasets.tasksets import label_tasks, save_taskset
from worldevolver.evals.envs.expert import replay_expert
from worldevolver.evals.envs.textworld import TextWorldEnv
from worldevolver.evals.envs.textworld.games import QUEST_LENGTHS, parse_task_id, prefetch

NAME = "textworld_test30"
OUT = Path(__file__).resolve().parents[1] / "evals" / "data" / f"{NAME}_tasks.json"


def build(per_length: int = 6, out: Path = OUT) -> Path:
    """Replay test games in seed order until every quest length has ``per_length`` winning games."""
    env = TextWorldEnv()
    ids = env.list_tasks("test")
    prefetch(ids[: per_length * len(QUEST_LENGTHS) + 10])
    rows, skipped = [], []
    counts = dict.fromkeys(QUEST_LENGTHS, 0)
    for tid in ids:
        length = parse_task_id(tid).quest_length
        if counts.get(length, per_length) >= per_length:
            continue
        rep = replay_expert(env, tid)
        if not rep.won:
            skipped.append(tid)
            continue
        counts[length] += 1
        rows.append({"id": tid, "task_type": rep.task_type, "goal": rep.goal, "plan_length": rep.plan_length,
                     "expert_won": rep.won})
        if all(n >= per_length for n in counts.values()):
            break
    env.close()
    tasks = label_tasks("textworld", rows)
    path = save_taskset(NAME, tasks, out)
    lengths = sorted(t.plan_length for t in tasks)
    print(f"{NAME}: {len(tasks)} tasks, walkthrough lengths {lengths}, "
          f"{sum(t.difficulty == 'easy' for t in tasks)} easy; skipped (walkthrough lost): {skipped}; wrote {path}")
    return path


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-length", type=int, default=6)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    t0 = time.perf_counter()
    build(args.per_length, args.out)
    print(f"done in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
