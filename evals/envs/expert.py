"""Replay an environment's expert plan and report whether the simulator reaches the goal."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from worldevolver.evals.envs.base import TextEnv


class ExpertReplay(BaseModel):
    """Outcome of playing the expert plan of one task."""

    model_config = ConfigDict(frozen=True)

    task_id: str
    task_type: str
    goal: str
    plan_length: int
    steps: int
    won: bool
    score: float
    last_observation: str


def replay_expert(env: TextEnv, task: str, max_steps: int | None = None) -> ExpertReplay:
    """Reset ``task`` and play the expert plan from the start until done or exhausted.

    ``max_steps`` caps the replay (None: the whole plan; ScienceWorld gold paths reach
    763 steps, so give the simulator a step limit to match).

    A plan that ends without a win is reported as such (``won=False``), never hidden.
    """
    start = env.reset(task)
    plan = env.expert_plan()
    steps, won, score, last = 0, False, 0.0, start.observation
    for action in plan if max_steps is None else plan[:max_steps]:
        result = env.step(action)
        steps, won, score, last = steps + 1, result.won, result.score, result.observation
        if result.done:
            break
    return ExpertReplay(
        task_id=start.task_id,
        task_type=start.task_type,
        goal=start.goal,
        plan_length=len(plan),
        steps=steps,
        won=won,
        score=score,
        last_observation=last,
    )
