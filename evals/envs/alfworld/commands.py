"""ALFWorld command normalisation and task-type names.

The ALFWorld 0.4.x game files place objects with ``move X to Y``; the ALFWorld paper,
ReAct and AgentBoard prompts write ``put X in/on Y``. Both are accepted: the prompt form
is rewritten to the engine form before stepping. Admissible-command lists (what prompts
show to agents) are the engine's own, so they read ``move X to Y``.
"""

from __future__ import annotations

import re

_PUT_RE = re.compile(
    r"^put\s+(?P<obj>.+?)\s+(?:in\s*/\s*on|in|on|into|onto|to)\s+(?P<recep>.+)$", re.IGNORECASE
)
_SPACE_RE = re.compile(r"\s+")

# Folder-name prefix -> short task type.
TASK_TYPES: dict[str, str] = {
    "pick_and_place_simple": "pick",
    "look_at_obj_in_light": "look",
    "pick_clean_then_place_in_recep": "clean",
    "pick_heat_then_place_in_recep": "heat",
    "pick_cool_then_place_in_recep": "cool",
    "pick_two_obj_and_place": "pick2",
}


def to_engine_command(action: str) -> str:
    """Rewrite ``put X in Y`` / ``put X on Y`` / ``put X in/on Y`` as ``move X to Y``.

    Other commands are returned with whitespace collapsed and otherwise unchanged.
    """
    text = _SPACE_RE.sub(" ", action).strip()
    match = _PUT_RE.match(text)
    if match:
        return f"move {match['obj']} to {match['recep']}"
    return text


def task_type_from_path(path: str) -> str:
    """Short task type (pick, look, clean, heat, cool, pick2) from a game's folder path.

    Raises:
        ValueError: no ALFWorld task folder in ``path``.
    """
    for part in reversed(str(path).replace("\\", "/").split("/")):
        prefix = part.split("-", 1)[0]
        if prefix in TASK_TYPES:
            return TASK_TYPES[prefix]
    raise ValueError(f"no ALFWorld task folder in {path!r}")


def goal_from_observation(observation: str) -> str:
    """The text after ``Your task is to: `` (empty if absent)."""
    marker = "Your task is to: "
    return observation.split(marker)[-1].strip() if marker in observation else ""
