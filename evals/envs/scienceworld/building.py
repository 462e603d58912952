"""How ``build-transitions`` plays ScienceWorld: task selection, off-plan insertions, the episode player.

Off-plan kinds are those of :mod:`worldevolver.evals.datasets.offplan` except ``go_and_back``;
none moves anything, and none is ever ``focus on`` (focusing on the wrong object fails the task).
"""

from __future__ import annotations

import random
from typing import Any

from worldevolver.evals.datasets.offplan import malformed
from worldevolver.evals.envs.base import EnvReset
from worldevolver.evals.envs.spec import Recorder

# Real ScienceWorld object names that a given scene may or may not contain.
ABSENT_OBJECTS = (
    "telescope", "microscope", "bunsen burner", "hammer", "umbrella", "guitar", "magnet", "test tube rack",
    "crowbar", "skateboard",
)  # fmt: skip


def select_tasks(env: Any, split: str, n: int, seed: int) -> list[str]:
    """``n`` variations of ``split``: task types in a seeded order, round-robin, one seeded variation each time.

    No variation is chosen twice; fewer than ``n`` come back when the split runs out.
    """
    rng = random.Random(f"select:{seed}")
    names = list(env.task_names())
    rng.shuffle(names)
    pools = {name: env.variations(name, split) for name in names}
    chosen: list[str] = []
    while len(chosen) < n and any(pools.values()):
        for name in names:
            if len(chosen) >= n:
                break
            if pools[name]:
                var = pools[name].pop(rng.randrange(len(pools[name])))
                chosen.append(f"{name}:{var}")
    return chosen


def off_plan(rng: random.Random, next_action: str, admissible: list[str]) -> tuple[str, list[str]]:
    """A ScienceWorld off-plan insertion ``(kind, actions)`` that moves nothing.

    A ``look at`` whose reply is an ambiguity prompt is answered by :func:`play_episode` with
    ``0`` (another look).
    """
    kind = rng.choice(("malformed", "absent_object", "useless_valid", "repeat_look"))
    mentioned = " ".join(admissible)
    if kind == "malformed":
        targets = sorted({a[8:] for a in admissible if a.startswith("look at ")})
        return kind, [malformed(next_action, rng, targets)]
    if kind == "absent_object":
        names = [n for n in ABSENT_OBJECTS if n not in mentioned] or ["unicorn"]
        verb = rng.choice(("pick up", "open", "look at", "activate", "move"))
        obj = rng.choice(names)
        return kind, [f"{verb} {obj}" if verb != "move" else f"move {obj} to inventory"]
    if kind == "useless_valid":
        useless = sorted(a for a in admissible if a.startswith(("look at ", "read ")))
        return kind, [rng.choice(useless or ["look around"])]
    return kind, [rng.choice(("look around", "inventory"))]


def play_episode(env: Any, start: EnvReset, rng: random.Random, rate: float, rec: Recorder) -> None:
    """Play the gold path through ``rec``, an off-plan insertion before a step with chance ``rate``."""
    for action in env.expert_plan():
        if rec.full or (rec.last is not None and rec.last.done):
            return
        if rng.random() < rate:
            kind, extra = off_plan(rng, action, env.admissible_actions())
            for off in extra:
                if rec.full:
                    break
                result = rec.step(off, kind)
                if result.observation.startswith("Ambiguous request") and not rec.full:
                    rec.step("0", kind)  # the first reading; every ambiguous off-plan action is a look
        if rec.full:
            return
        rec.step(action)
