"""Realistic off-plan actions that leave the simulator's state unchanged: the shared part.

Each environment's episode player (``play_episode`` of its :class:`~worldevolver.evals.envs.spec.EnvSpec`)
inserts, before some plan actions, a short list of actions (usually one; "go to and back" is
two) of one of these kinds:

* ``malformed``: a garbled or unknown command (a typo of the next plan action, a verb
  the parser does not know, a command without its object).
* ``absent_object``: a well-formed command on an object that is not in the scene.
* ``useless_valid``: an admissible action that is not on the plan and changes nothing
  (examine/look at/read).
* ``repeat_look``: the environment's look command or ``inventory`` again.
* ``go_and_back``: go to another place and return.

This module holds what the environments share: the kind names, :func:`typo` and :func:`malformed`.
"""

from __future__ import annotations

import random

OFF_PLAN_KINDS = ("malformed", "absent_object", "useless_valid", "repeat_look", "go_and_back")
UNKNOWN_VERBS = ("search", "grab", "climb", "jump", "walk to", "check", "fetch")


def typo(action: str, rng: random.Random) -> str:
    """``action`` with two adjacent letters of its first word swapped (or a letter dropped)."""
    verb, _, rest = action.partition(" ")
    if len(verb) >= 3:
        i = rng.randrange(len(verb) - 1)
        swapped = verb[:i] + verb[i + 1] + verb[i] + verb[i + 2 :]
        verb = swapped if swapped != verb else verb[1:]
    else:
        verb = verb + verb[-1]
    return f"{verb} {rest}".strip()


def malformed(next_action: str, rng: random.Random, objects: list[str]) -> str:
    """A ``malformed`` insertion: a typo of ``next_action``, an unknown verb on an object, or the verb alone."""
    choice = rng.randrange(3)
    if choice == 0:
        return typo(next_action, rng)
    if choice == 1 and objects:
        return f"{rng.choice(UNKNOWN_VERBS)} {rng.choice(objects)}"
    return next_action.split(" ")[0]  # the verb alone
