"""Transition-set building on TextWorld: task selection and walkthrough play with off-plan insertions.

Off-plan actions (kinds as in :mod:`worldevolver.evals.datasets.offplan`) are chosen so the
game state does not change, so the walkthrough still applies after them:

* ``malformed``: the next plan action with its verb typo'd, or an unknown verb on a present
  object (TextWorld: "That's not a verb I recognise."). Never a verb alone: the interpreter
  completes ``drop`` or ``open`` with the only candidate object, which changes the state.
* ``absent_object``: a well-formed command on an object the game does not have.
* ``useless_valid``: an admissible ``examine X``, ``look`` or ``inventory``.
* ``repeat_look``: ``look`` / ``inventory``.
* ``go_and_back``: an admissible ``go <dir>`` and the way back.

After every insertion the tracked facts, the inventory and the room description are
compared with their values before it; a difference raises ``RuntimeError``.
"""

from __future__ import annotations

import random
from typing import Any

from worldevolver.evals.datasets.offplan import typo
from worldevolver.evals.envs.base import EnvReset
from worldevolver.evals.envs.spec import Recorder

OPPOSITE = {"north": "south", "south": "north", "east": "west", "west": "east"}
# Words no generated game uses as a verb or an object (checked against each game's entities).
UNKNOWN_VERBS = ("grab", "fetch", "use", "bake", "fix", "paint", "wash", "shake", "fold", "lift")  # measured
ABSENT_OBJECTS = (
    "unicorn", "telescope", "violin", "skateboard", "umbrella", "lantern", "trophy", "parrot", "anvil", "compass",
)
_KINDS = ("malformed", "absent_object", "useless_valid", "repeat_look")
_VERBS = frozenset({
    "go", "take", "drop", "put", "insert", "open", "close", "lock", "unlock", "eat", "examine", "look",
    "inventory", "get", "pick", "carry", "hold", "x", "l", "i", "g", "z", "wait", "again", "remove", "discard",
    "place", "throw", "check", "walk", "run", "shut", "search", "attack", "break", "smash", "push", "pull", "turn",
})


def select_tasks(env: Any, split: str, n: int, seed: int) -> list[str]:
    """``n`` task ids of ``split``, a sample fixed by ``seed`` (in sampled order)."""
    ids = env.list_tasks(split)
    return random.Random(f"select:{seed}").sample(ids, min(n, len(ids)))


def _typo(action: str, rng: random.Random) -> str:
    """A typo of ``action``'s verb that is not itself a verb the interpreter knows."""
    for _ in range(8):
        text = typo(action, rng)
        if text.split(" ")[0].lower() not in _VERBS:
            return text
    return "x" + action.replace(" ", "", 1)


def off_plan(
    rng: random.Random, next_action: str, admissible: list[str], entities: set[str]
) -> tuple[str, list[str]]:
    """One off-plan insertion ``(kind, actions)`` before ``next_action``."""
    examines = [a for a in admissible if a.startswith("examine ")]
    objects = sorted(a[len("examine "):] for a in examines)
    gos = [a for a in admissible if a.startswith("go ") and a[3:] in OPPOSITE]
    kinds = list(_KINDS) + (["go_and_back"] if gos else [])
    kind = rng.choice(kinds)
    if kind == "malformed":
        if objects and rng.random() < 0.5:
            return kind, [f"{rng.choice(UNKNOWN_VERBS)} {rng.choice(objects)}"]
        return kind, [_typo(next_action, rng)]
    if kind == "absent_object":
        words = " ".join(entities).lower().split()
        name = rng.choice([n for n in ABSENT_OBJECTS if n not in words] or ["zorkmid"])
        forms = [f"take {name}", f"examine {name}", f"open {name}", f"eat {name}"]
        if objects:
            forms.append(f"put {name} on {rng.choice(objects)}")
        return kind, [rng.choice(forms)]
    if kind == "useless_valid":
        return kind, [rng.choice(examines + ["look", "inventory"])]
    if kind == "go_and_back":
        go = rng.choice(gos)
        return kind, [go, f"go {OPPOSITE[go[3:]]}"]
    return kind, [rng.choice(("look", "inventory"))]


def play_episode(env: Any, start: EnvReset, rng: random.Random, off_plan_rate: float, recorder: Recorder) -> None:
    """Play the walkthrough of the reset game through ``recorder``, inserting off-plan actions.

    Raises:
        RuntimeError: an insertion changed the game state (a bug in :func:`off_plan`).
    """
    for action in env.expert_plan():
        if recorder.full or (recorder.last is not None and recorder.last.done):
            return
        if rng.random() < off_plan_rate:
            before = env.snapshot()
            kind, extra = off_plan(rng, action, env.admissible_actions(), env.entity_names())
            for off in extra:
                if recorder.full:
                    break
                recorder.step(off, kind)
            if env.snapshot() != before and not recorder.full:
                raise RuntimeError(f"off-plan {kind} {extra} changed the state of {start.task_id}")
        if recorder.full:
            return
        recorder.step(action)
