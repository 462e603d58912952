"""Realistic off-plan actions that leave the simulator's state unchanged.

Each generator returns a kind label and a short list of actions (usually one; "go to
and back" is two) for the builder to insert before the next plan action. Kinds:

* ``malformed``: a garbled or unknown command (a typo of the next plan action, a verb
  the parser does not know, a command without its object).
* ``absent_object``: a well-formed command on an object that is not in the scene.
* ``useless_valid``: an admissible action that is not on the plan and changes nothing
  (examine/look at/read).
* ``repeat_look``: ``look`` / ``look around`` / ``inventory`` again.
* ``go_and_back`` (ALFWorld): go to another receptacle and return.
"""

from __future__ import annotations

import random

OFF_PLAN_KINDS = ("malformed", "absent_object", "useless_valid", "repeat_look", "go_and_back")

# Real ALFWorld/ScienceWorld object names that a given scene may or may not contain.
_ALFWORLD_ABSENT = (
    "basketball",
    "teddybear",
    "laptop",
    "baseballbat",
    "tennisracket",
    "vase",
    "boots",
    "watch",
    "statue",
    "cellphone",
    "keychain",
    "remotecontrol",
    "pillow",
    "soapbar",
    "kettle",
)
_ALFWORLD_RECEPS = ("safe", "ottoman", "bathtubbasin", "coffeetable", "toaster", "cart", "handtowelholder")
_SCIENCEWORLD_ABSENT = (
    "telescope",
    "microscope",
    "bunsen burner",
    "hammer",
    "umbrella",
    "guitar",
    "magnet",
    "test tube rack",
    "crowbar",
    "skateboard",
)
_UNKNOWN_VERBS = ("search", "grab", "climb", "jump", "walk to", "check", "fetch")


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


def _malformed(next_action: str, rng: random.Random, objects: list[str]) -> str:
    choice = rng.randrange(3)
    if choice == 0:
        return typo(next_action, rng)
    if choice == 1 and objects:
        return f"{rng.choice(_UNKNOWN_VERBS)} {rng.choice(objects)}"
    return next_action.split(" ")[0]  # the verb alone


def alfworld_off_plan(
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
        return kind, [_malformed(next_action, rng, objects)]
    if kind == "absent_object":
        names = [n for n in _ALFWORLD_ABSENT if not any(e.startswith(n + " ") for e in entities)]
        receps = [n for n in _ALFWORLD_RECEPS if not any(e.startswith(n + " ") for e in entities)]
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


def scienceworld_off_plan(
    rng: random.Random, next_action: str, admissible: list[str]
) -> tuple[str, list[str]]:
    """A ScienceWorld off-plan insertion ``(kind, actions)`` that moves nothing.

    Never ``focus on`` (focusing on the wrong object fails the task). A ``look at`` whose
    reply is an ambiguity prompt is answered by the builder with ``0`` (another look).
    """
    kind = rng.choice(("malformed", "absent_object", "useless_valid", "repeat_look"))
    mentioned = " ".join(admissible)
    if kind == "malformed":
        targets = sorted({a[8:] for a in admissible if a.startswith("look at ")})
        return kind, [_malformed(next_action, rng, targets)]
    if kind == "absent_object":
        names = [n for n in _SCIENCEWORLD_ABSENT if n not in mentioned] or ["unicorn"]
        verb = rng.choice(("pick up", "open", "look at", "activate", "move"))
        obj = rng.choice(names)
        return kind, [f"{verb} {obj}" if verb != "move" else f"move {obj} to inventory"]
    if kind == "useless_valid":
        useless = sorted(a for a in admissible if a.startswith(("look at ", "read ")))
        return kind, [rng.choice(useless or ["look around"])]
    return kind, [rng.choice(("look around", "inventory"))]
