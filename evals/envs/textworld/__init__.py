"""TextWorld: seeded games made by TextWorld's own generator, as the third environment.

``SPEC`` is what the runners read. Importing this package is cheap: ``textworld`` is
imported when a game is first generated or played, DSPy when a prompt is first read.
"""

from __future__ import annotations

from worldevolver.evals.envs.spec import EnvSpec
from worldevolver.evals.envs.textworld.env import TextWorldEnv, clean_feedback, strip_banner
from worldevolver.evals.envs.textworld.games import SPLITS, GameSpec, ensure_game, parse_task_id, split_task_ids
from worldevolver.evals.envs.textworld.play import off_plan, play_episode, select_tasks
from worldevolver.evals.envs.textworld.prompts import AGENT_PROMPTS
from worldevolver.memory.factorizers import Factorizer

# Observation prefixes with which the game refuses an action (measured on generated games).
REJECTIONS: tuple[str, ...] = (
    "You can't see any such thing.",
    "That's not a verb I recognise.",
    "You can't go that way.",
    "What do you want to ",
    "You have to ",
    "First you would have to ",
    "You haven't got that.",
    "You already have that.",
    "You need to take ",
    "That's fixed in place.",
    "That's plainly inedible.",
    "That's already ",
    "That's locked at the moment.",
    "That's unlocked at the moment.",
    "That doesn't seem to fit the lock.",
    "Putting things on the ",
    "That can't contain things.",
    "It isn't something you can ",
    "I beg your pardon?",
    "You'll have to say which compass direction to go in.",
    "I only understood you as far as ",
    "You see nothing unexpected in that direction.",
    "Violence isn't the answer to this one.",
)


def _factorizer() -> Factorizer:
    from worldevolver.memory.parsers.textworld import TextWorldParser

    return TextWorldParser()


SPEC = EnvSpec(
    key="textworld",
    display_name="TextWorld",
    make=TextWorldEnv,
    factorizer=_factorizer,
    agent_prompts=AGENT_PROMPTS,
    demos_file="agent_demos_textworld.json",
    rejections=REJECTIONS,
    default_split="valid",
    splits=SPLITS,
    taskset="textworld_test30",
    fast_preset={"rules_order": "stable", "k_episodic": 1, "memo_min_agree": 1},
    progress_definition="points / max points of the game (0 until the quest is done), max over steps and trials",
    select_tasks=select_tasks,
    play_episode=play_episode,
    shipped_sets={"textworld-small": "textworld_small.json"},
)

__all__ = [
    "REJECTIONS",
    "SPEC",
    "SPLITS",
    "GameSpec",
    "TextWorldEnv",
    "clean_feedback",
    "ensure_game",
    "off_plan",
    "parse_task_id",
    "play_episode",
    "select_tasks",
    "split_task_ids",
    "strip_banner",
]
