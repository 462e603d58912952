"""How ``build-transitions`` plays ALFWorld: task selection, off-plan insertions, the episode player.

Off-plan kinds are those of :mod:`worldevolver.evals.datasets.offplan`; on ALFWorld every
insertion is checked against the PDDL facts (an insertion that changes them raises
``RuntimeError``), so the stored walkthrough still applies after it.
"""

from __future__ import annotations

import random
from typing import Any

from worldevolver.evals.datasets.offplan import malformed
from worldevolver.evals.envs.base import EnvReset
from worldevolver.evals.envs.spec import Recorder

# Real ALFWorld object names that a given scene may or may not contain.
ABSENT_OBJECTS = (
    "basketball", "teddybear", "laptop", "baseballbat", "tennisracket", "vase", "boots", "watch", "statue",
    "cellphone", "keychain", "remotecontrol", "pillow", "soapbar", "kettle",
)  # fmt: skip
ABSENT_RECEPTACLES = ("safe", "ottoman", "bathtubbasin", "coffeetable", "toaster", "cart", "handtowelholder")


def select_tasks(env: Any, split: str, n: int, seed: int) -> list[str]:
    """``n`` games of ``split``: a seeded sample of the split's game ids."""
    rng = random.Random(f"select:{seed}")
    ids = env.list_tasks(split)
    return rng.sample(ids, min(n, len(ids)))


def off_plan(
    rng: random.Random,
    next_action: str,
    admissible: list[str],
    entities: set[str],
    location: str | None,
) -> tuple[str, list[str]]:
    """An ALFWorld off-plan insertion ``(kind, actions)``; none of them changes the state."""
    objects = sorted(entities)
    kinds = ["malformed", "absent_object", "useless_valid", "repeat_look"]
    gotos = [a for a in admissible if a.startswith("go to ") and a[6:] != location]
    if location and gotos:
        kinds.append("go_and_back")
    kind = rng.choice(kinds)
    if kind == "malformed":
        return kind, [malformed(next_action, rng, objects)]
    if kind == "absent_object":
        names = [n for n in ABSENT_OBJECTS if not any(e.startswith(n + " ") for e in entities)]
        receps = [n for n in ABSENT_RECEPTACLES if not any(e.startswith(n + " ") for e in entities)]
        obj = f"{rng.choice(names or ['unicorn'])} 1"
        where = location or rng.choice(objects or ["desk 1"])
        forms = [f"take {obj} from {where}", f"examine {obj}", f"go to {rng.choice(receps or ['safe'])} 1"]
        return kind, [rng.choice(forms)]
    if kind == "useless_valid":
        useless = [a for a in admissible if a.startswith("examine ") or a in ("look", "inventory")]
        return kind, [rng.choice(useless or ["look"])]
    if kind == "go_and_back":
        assert location is not None
        return kind, [rng.choice(gotos), f"go to {location}"]
    return kind, [rng.choice(("look", "inventory"))]


def play_episode(env: Any, start: EnvReset, rng: random.Random, rate: float, rec: Recorder) -> None:
    """Play the walkthrough through ``rec``, an off-plan insertion before a step with chance ``rate``."""
    location: str | None = None
    for action in env.expert_plan():
        if rec.full or (rec.last is not None and rec.last.done):
            return
        if rng.random() < rate:
            before = env.facts()
            kind, extra = off_plan(rng, action, env.admissible_actions(), env.entity_names(), location)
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
