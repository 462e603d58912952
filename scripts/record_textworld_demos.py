#!/usr/bin/env python
"""Record the TextWorld agents' in-context demonstrations: walkthroughs of TRAINING games only.

Plays the walkthrough of the first ``--n`` ``train`` games (seeds 0, 1, 2: quest lengths
3, 4, 5) and stores every real (action, observation) turn in
``evals/data/agent_demos_textworld.json``, in the shape of ``agent_demos_alfworld.json``.

Usage: python scripts/record_textworld_demos.py [--n 3]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from worldevolver.evals.envs.textworld import TextWorldEnv

OUT = Path(__file__).resolve().parents[1] / "evals" / "data" / "agent_demos_textworld.json"


def play(env: TextWorldEnv, task: str, max_steps: int = 40) -> dict:
    """Replay the walkthrough of ``task`` and return the demonstration."""
    start = env.reset(task)
    steps, won = [], False
    for action in env.expert_plan()[:max_steps]:
        result = env.step(action)
        steps.append({"action": action, "observation": result.observation})
        won = result.won
        if result.done:
            break
    return {"task_id": start.task_id, "task_type": start.task_type, "goal": start.goal,
            "initial_observation": start.observation, "steps": steps, "won": won}


def record(n: int = 3) -> list[dict]:
    """The first ``n`` winning walkthroughs of the ``train`` split."""
    demos = []
    with TextWorldEnv() as env:
        for task in env.list_tasks("train"):
            demo = play(env, task)
            if demo["won"]:
                demos.append(demo)
            if len(demos) >= n:
                break
    return demos


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    demos = record(args.n)
    source = "walkthrough replays of training games (scripts/record_textworld_demos.py)"
    payload = {"env": "textworld", "source": source, "split": "train", "demos": demos}
    args.out.write_text(json.dumps(payload, indent=1, ensure_ascii=False) + "\n")
    print(f"{args.out}: {len(demos)} demos, {[d['task_id'] for d in demos]}")


if __name__ == "__main__":
    main()
