"""Record the agents' in-context demonstrations: expert runs of TRAINING games only.

Plays the expert plan of a few ALFWorld ``train`` games and ScienceWorld ``train``
variations (never an evaluation task) and stores each real (action, observation) turn in
the file its spec names (``demos_file``, under ``evals/data/``). ScienceWorld runs with the AgentBoard
simplifications the planning evaluation uses.

    python scripts/record_agent_demos.py
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from worldevolver.evals.envs.alfworld.commands import task_type_from_path
from worldevolver.evals.envs.registry import get_env, get_spec

DATA = Path(__file__).resolve().parents[1] / "evals" / "data"
# Short, successful training tasks of distinct types (chosen by plan length, see --list).
ALFWORLD_TYPES = ("pick", "look")
SCIENCEWORLD_TASKS = ("find-non-living-thing", "lifespan-longest-lived")


def play(env, task: str, max_steps: int = 40) -> dict:
    """Replay the expert plan of ``task`` and return the demonstration."""
    start = env.reset(task)
    steps, won = [], False
    for action in env.expert_plan()[:max_steps]:
        result = env.step(action)
        steps.append({"action": action, "observation": result.observation.strip()})
        won = result.won
        if result.done:
            break
    return {"task_id": start.task_id, "task_type": start.task_type, "goal": start.goal,
            "initial_observation": start.observation.strip(), "steps": steps, "won": won}


def record_alfworld(per_type: int = 1) -> list[dict]:
    env = get_env("alfworld")
    demos = []
    for kind in ALFWORLD_TYPES:
        ids = [t for t in env.list_tasks("train") if task_type_from_path(t) == kind]
        for tid in ids:
            demo = play(env, tid)
            if demo["won"]:
                demos.append(demo)
            if sum(d["task_type"] == kind for d in demos) >= per_type:
                break
    env.close()
    return demos


def record_scienceworld() -> list[dict]:
    env = get_env("scienceworld", simplifications="agentboard")
    demos = []
    for name in SCIENCEWORLD_TASKS:
        for var in env.variations(name, "train")[:5]:
            demo = play(env, f"{name}:{var}")
            if demo["won"]:
                demos.append(demo)
                break
    env.close()
    return demos


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=("alfworld", "scienceworld", "both"), default="both")
    args = parser.parse_args()
    for env_name, recorder in (("alfworld", record_alfworld), ("scienceworld", record_scienceworld)):
        if args.env not in (env_name, "both"):
            continue
        demos = recorder()
        payload = {"env": env_name, "source": "expert-plan replays of training tasks (scripts/record_agent_demos.py)",
                   "split": "train", "demos": demos}
        path = DATA / get_spec(env_name).demos_file
        path.write_text(json.dumps(payload, indent=1, ensure_ascii=False) + "\n")
        print(f"{path}: {len(demos)} demos, {[d['task_id'] for d in demos]}")


if __name__ == "__main__":
    main()
