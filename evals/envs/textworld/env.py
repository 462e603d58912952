"""TextWorld behind :class:`TextEnv`: seeded generated games played through ``textworld.start``.

Task ids name generated games (see :mod:`.games`). The goal is the game's objective text;
the first observation is the objective and the starting room with TextWorld's ASCII-art
banner removed; every observation loses the interpreter's trailing prompt and status line
(``>  -= Office =-0/5``) and its restart question. ``score`` is points / max points (the
generated games have one quest worth one point, so it is 0.0 until the win), ``won`` and
``done`` come from the game. ``expert_plan`` is TextWorld's winning policy from the current
state (the walkthrough right after a reset); every reply carries it (``expert_replans``).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Any

from worldevolver.evals.envs.base import EnvReset, EnvStep, TextEnv, validate_action
from worldevolver.evals.envs.errors import EnvNotResetError
from worldevolver.evals.envs.textworld.games import ensure_game, parse_task_id, split_task_ids

_HAS_WORD = re.compile(r"[A-Za-z0-9]")
_PROMPT_RE = re.compile(r"\n\s*>[^\n]*\s*$")
_RESTART = "Would you like to RESTART, RESTORE a saved game, QUIT or UNDO the last command?"
_BLANKS = re.compile(r"\n\s*\n(?:\s*\n)+")


def strip_banner(feedback: str) -> str:
    """Drop the leading ASCII-art ``TextWorld`` banner (lines without a letter or digit)."""
    lines = feedback.split("\n")
    start = next((i for i, line in enumerate(lines) if _HAS_WORD.search(line)), len(lines))
    return "\n".join(lines[start:])


def clean_feedback(feedback: str) -> str:
    """The game's reply without the banner, the trailing prompt/status line and the restart question."""
    text = _PROMPT_RE.sub("", strip_banner(feedback).rstrip())
    text = text.replace(_RESTART, "")
    lines = [line.strip() for line in text.split("\n")]
    return _BLANKS.sub("\n\n", "\n".join(lines)).strip()


def task_type_of(task: str) -> str:
    """``quest-<length>`` of a task id."""
    return f"quest-{parse_task_id(task).quest_length}"


class TextWorldEnv(TextEnv):
    """Generated TextWorld games as a :class:`TextEnv`.

    Args:
        cache_dir: where generated games are kept (default: see :func:`.games.cache_root`).
    """

    name = "textworld"

    def __init__(self, cache_dir: str | Path | None = None) -> None:
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self._env: Any = None
        self._gamefile: str | None = None
        self._state: Any = None
        self._task_id: str | None = None
        self._done = False

    def list_tasks(self, split: str) -> list[str]:
        """Task ids of ``split`` (train, valid, test) in seed order."""
        return split_task_ids(split)

    def game_file(self, task: str) -> Path:
        """The compiled game of ``task`` (generated and cached on first use)."""
        return ensure_game(task, self.cache_dir)

    def _open(self, gamefile: str) -> None:
        if self._env is not None and self._gamefile == gamefile:
            return
        import textworld

        self._close_game()
        infos = textworld.EnvInfos(
            admissible_commands=True, policy_commands=True, objective=True, max_score=True, score=True,
            won=True, lost=True, facts=True, inventory=True, description=True, entities=True,
            extras=["walkthrough"],
        )
        with warnings.catch_warnings():  # Jericho: "not fully supported" (TextWorld tracks the state itself)
            warnings.filterwarnings("ignore", message=".*is not fully supported")
            self._env = textworld.start(gamefile, infos)
        self._gamefile = gamefile

    def reset(self, task: str) -> EnvReset:
        """Start the game ``task``.

        Raises:
            UnknownTaskError: malformed id or settings TextWorld cannot generate.
        """
        path = self.game_file(task)
        self._open(str(path))
        self._state = self._env.reset()
        self._task_id, self._done = parse_task_id(task).task_id, False
        return EnvReset(
            env=self.name,
            task_id=self._task_id,
            task_type=task_type_of(self._task_id),
            goal=str(self._state["objective"]).strip(),
            observation=clean_feedback(self._state.feedback),
            admissible_actions=self.admissible_actions(),
            expert_plan=self.expert_plan(),
            expert_replans=True,
        )

    def _require_episode(self) -> None:
        if self._state is None:
            raise EnvNotResetError("call reset(task) first")

    def score(self) -> float:
        """Points / max points now, in [0, 1]."""
        self._require_episode()
        top = self._state["max_score"] or 1
        return min(max(float(self._state["score"] or 0) / top, 0.0), 1.0)

    def step(self, action: str) -> EnvStep:
        """Apply ``action``; ``reward`` is the score gained by it.

        Raises:
            EnvNotResetError: no episode, or the game has ended (the interpreter would read
                ``restart``/``undo`` as answers to its end-of-game question).
        """
        self._require_episode()
        text = validate_action(action)
        if self._done:
            raise EnvNotResetError(f"the game {self._task_id} is over; call reset(task)")
        before = self.score()
        self._state, _points, done = self._env.step(text)
        self._done = bool(done)
        after = self.score()
        return EnvStep(
            action=text,
            observation=clean_feedback(self._state.feedback),
            score=after,
            reward=after - before,
            done=self._done,
            won=bool(self._state["won"]),
            admissible_actions=self.admissible_actions(),
            expert_plan=self.expert_plan(),
        )

    def admissible_actions(self) -> list[str]:
        """TextWorld's admissible commands (sorted)."""
        self._require_episode()
        return list(self._state["admissible_commands"] or [])

    def inventory(self) -> str:
        """The game's inventory text (spends no turn)."""
        self._require_episode()
        return clean_feedback(self._state["inventory"] or "")

    def description(self) -> str:
        """The current room's description, as ``look`` prints it (spends no turn)."""
        self._require_episode()
        return clean_feedback(self._state["description"] or "")

    def expert_plan(self) -> list[str]:
        """TextWorld's winning policy from the current state (the walkthrough after a reset)."""
        self._require_episode()
        return list(self._state["policy_commands"] or [])

    def walkthrough(self) -> list[str]:
        """The walkthrough stored with the game, from the initial state."""
        self._require_episode()
        return list(self._state.get("extra.walkthrough") or [])

    def entity_names(self) -> set[str]:
        """Names of every entity of the game (rooms excluded; directions included)."""
        self._require_episode()
        return set(self._state["entities"] or [])

    def facts(self) -> frozenset[str]:
        """TextWorld's tracked state facts, as strings (equal for equal world states)."""
        self._require_episode()
        return frozenset(str(f) for f in self._state["facts"] or [])

    def snapshot(self) -> tuple[frozenset[str], str, str]:
        """Facts, inventory and room description: what an off-plan action must leave unchanged."""
        return self.facts(), self.inventory(), self.description()

    def _close_game(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env = self._gamefile = self._state = None

    def close(self) -> None:
        """Close the current game (idempotent)."""
        self._close_game()
        self._task_id, self._done = None, False
