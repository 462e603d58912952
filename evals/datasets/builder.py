"""Play real games with the expert plan, insert off-plan actions, record Word2World data.

Every recorded observation is the simulator's true reply. Off-plan actions (see
:mod:`worldevolver.evals.datasets.offplan` and each environment's ``play_episode``) are
chosen so they do not change the game state, so the expert plan still applies afterwards;
each record says whether the game was won in the end. Runs are deterministic for a seed.
"""

from __future__ import annotations

import random
from collections.abc import Iterable
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator
from tqdm import tqdm

from worldevolver.evals.datasets.word2world import Trajectory
from worldevolver.evals.envs.base import EnvStep, TextEnv
from worldevolver.evals.envs.registry import get_spec, list_envs


class BuildConfig(BaseModel):
    """What to build."""

    model_config = ConfigDict(frozen=True)

    env: str = Field(description="a registered environment")
    split: str
    n: int = Field(ge=1, description="number of trajectories (games / variations)")
    seed: int = 0
    off_plan_rate: float = Field(
        0.15, ge=0.0, le=1.0, description="chance of an insertion before a plan step"
    )
    max_steps: int | None = Field(None, ge=1, description="truncate each trajectory to this many transitions")
    task_types: tuple[str, ...] | None = Field(
        None, description="only these task types (environments that name task types, e.g. ScienceWorld's boil)"
    )

    @field_validator("env")
    @classmethod
    def _registered(cls, value: str) -> str:
        if value not in list_envs():
            raise ValueError(f"unknown environment {value!r}; registered: {', '.join(list_envs())}")
        return value


class _Recorder:
    """Collects (action, reply) pairs and the off-plan marks of one episode."""

    def __init__(self, env: TextEnv, max_steps: int | None) -> None:
        self.env, self.max_steps = env, max_steps
        self.pairs: list[tuple[str, str]] = []
        self.off_plan: list[dict[str, Any]] = []
        self.last: EnvStep | None = None

    @property
    def full(self) -> bool:
        return self.max_steps is not None and len(self.pairs) >= self.max_steps

    def step(self, action: str, kind: str | None = None) -> EnvStep:
        result = self.env.step(action)
        if kind is not None:
            self.off_plan.append({"step": len(self.pairs), "kind": kind})
        self.pairs.append((action, result.observation))
        self.last = result
        return result


def play_episode(env: TextEnv, task: str, rng: random.Random, config: BuildConfig, index: int) -> Trajectory:
    """Play ``task`` along the expert plan with off-plan insertions; one Word2World record."""
    start = env.reset(task)
    rec = _Recorder(env, config.max_steps)
    get_spec(config.env).play_episode(env, start, rng, config.off_plan_rate, rec)
    last = rec.last
    return Trajectory.from_turns(
        f"{config.env}-{config.split}-s{config.seed}-{index:04d}",
        start.observation,
        rec.pairs,
        env=config.env,
        task=start.goal,
        task_type=start.task_type,
        task_id=start.task_id,
        split=config.split,
        won=bool(last and last.won),
        score=float(last.score) if last else 0.0,
        truncated=rec.full and not (last and last.done),
        off_plan=rec.off_plan,
    )


class _TaskTypes:
    """A view of ``env`` for task selection that lists only the chosen task types (same seeded order rule)."""

    def __init__(self, env: Any, task_types: tuple[str, ...]) -> None:
        if not hasattr(env, "task_names"):
            raise ValueError(f"{type(env).__name__} names no task types; drop --task-types")
        unknown = sorted(set(task_types) - set(env.task_names()))
        if unknown:
            raise ValueError(f"unknown task types {', '.join(unknown)}; known: {', '.join(env.task_names())}")
        self._env, self._types = env, task_types

    def task_names(self) -> list[str]:
        return [name for name in self._env.task_names() if name in self._types]

    def __getattr__(self, name: str) -> Any:
        return getattr(self._env, name)


def make_env(name: str) -> TextEnv:
    """The builder's simulator of ``name`` (its spec's ``builder_kwargs``, e.g. a long ScienceWorld step limit)."""
    spec = get_spec(name)
    return spec.make(**spec.builder_kwargs)


def build_transitions(
    config: BuildConfig, env: TextEnv | None = None, progress: bool = True
) -> list[Trajectory]:
    """Build ``config.n`` trajectories; ``env`` is reused if given (else made and closed).

    The tasks are the environment's seeded selection of ``config.n`` ids of the split.
    """
    own = env is None
    env = env or make_env(config.env)
    try:
        chooser = _TaskTypes(env, config.task_types) if config.task_types else env
        tasks = get_spec(config.env).select_tasks(chooser, config.split, config.n, config.seed)
        out: list[Trajectory] = []
        bar: Iterable[tuple[int, str]] = tqdm(
            list(enumerate(tasks)),
            desc=f"build {config.env}/{config.split}",
            disable=not progress,
            unit="traj",
        )
        for index, task in bar:
            rng = random.Random(f"play:{config.seed}:{index}:{task}")
            out.append(play_episode(env, task, rng, config, index))
        return out
    finally:
        if own:
            env.close()
