"""Play real games with the expert plan, insert off-plan actions, record Word2World data.

Every recorded observation is the simulator's true reply. Off-plan actions (see
:mod:`worldevolver.evals.datasets.offplan`) are chosen so they do not change the game
state, so the expert plan still applies afterwards; each record says whether the game was
won in the end. Runs are deterministic for a seed.
"""

from __future__ import annotations

import random
from collections.abc import Iterable
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field
from tqdm import tqdm

from worldevolver.evals.datasets.offplan import alfworld_off_plan, scienceworld_off_plan
from worldevolver.evals.datasets.word2world import Trajectory
from worldevolver.evals.envs.base import EnvReset, EnvStep, TextEnv
from worldevolver.evals.envs.registry import get_env

EnvName = Literal["alfworld", "scienceworld"]
DEFAULT_STEP_LIMIT = 2000  # ScienceWorld: gold paths reach 763 steps (plus off-plan insertions)


class BuildConfig(BaseModel):
    """What to build."""

    model_config = ConfigDict(frozen=True)

    env: EnvName
    split: str
    n: int = Field(ge=1, description="number of trajectories (games / variations)")
    seed: int = 0
    off_plan_rate: float = Field(
        0.15, ge=0.0, le=1.0, description="chance of an insertion before a plan step"
    )
    max_steps: int | None = Field(None, ge=1, description="truncate each trajectory to this many transitions")


def select_tasks(env: TextEnv, config: BuildConfig) -> list[str]:
    """``n`` task ids of the split, fixed by the seed.

    ALFWorld: a seeded sample of the split's games. ScienceWorld: task types in a seeded
    order, round-robin, one seeded variation of the split each time (no repeats).
    """
    rng = random.Random(f"select:{config.seed}")
    if config.env == "alfworld":
        ids = env.list_tasks(config.split)
        return rng.sample(ids, min(config.n, len(ids)))
    names = list(env.task_names())  # type: ignore[attr-defined]
    rng.shuffle(names)
    pools = {name: env.variations(name, config.split) for name in names}  # type: ignore[attr-defined]
    chosen: list[str] = []
    while len(chosen) < config.n and any(pools.values()):
        for name in names:
            if len(chosen) >= config.n:
                break
            if pools[name]:
                var = pools[name].pop(rng.randrange(len(pools[name])))
                chosen.append(f"{name}:{var}")
    return chosen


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


def _play_alfworld(env: Any, start: EnvReset, rng: random.Random, rate: float, rec: _Recorder) -> None:
    location: str | None = None
    for action in env.expert_plan():
        if rec.full or (rec.last is not None and rec.last.done):
            return
        if rng.random() < rate:
            before = env.facts()
            kind, extra = alfworld_off_plan(
                rng, action, env.admissible_actions(), env.entity_names(), location
            )
            for off in extra:
                if not rec.full:
                    rec.step(off, kind)
            if env.facts() != before and not rec.full:
                raise RuntimeError(f"off-plan {kind} {extra} changed the state of {start.task_id}")
        if rec.full:
            return
        result = rec.step(action)
        if action.startswith("go to ") and result.observation.startswith("You arrive at"):
            location = action[6:]


def _play_scienceworld(env: Any, start: EnvReset, rng: random.Random, rate: float, rec: _Recorder) -> None:
    for action in env.expert_plan():
        if rec.full or (rec.last is not None and rec.last.done):
            return
        if rng.random() < rate:
            kind, extra = scienceworld_off_plan(rng, action, env.admissible_actions())
            for off in extra:
                if rec.full:
                    break
                result = rec.step(off, kind)
                if result.observation.startswith("Ambiguous request") and not rec.full:
                    rec.step("0", kind)  # the first reading; every ambiguous off-plan action is a look
        if rec.full:
            return
        rec.step(action)


def play_episode(env: TextEnv, task: str, rng: random.Random, config: BuildConfig, index: int) -> Trajectory:
    """Play ``task`` along the expert plan with off-plan insertions; one Word2World record."""
    start = env.reset(task)
    rec = _Recorder(env, config.max_steps)
    play = _play_alfworld if config.env == "alfworld" else _play_scienceworld
    play(env, start, rng, config.off_plan_rate, rec)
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


def make_env(name: EnvName) -> TextEnv:
    """The builder's environment: ScienceWorld with a long step limit, ALFWorld's walkthrough."""
    if name == "scienceworld":
        return get_env(name, step_limit=DEFAULT_STEP_LIMIT)
    return get_env(name)


def build_transitions(
    config: BuildConfig, env: TextEnv | None = None, progress: bool = True
) -> list[Trajectory]:
    """Build ``config.n`` trajectories; ``env`` is reused if given (else made and closed)."""
    own = env is None
    env = env or make_env(config.env)
    try:
        tasks = select_tasks(env, config)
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
