"""ALFWorld behind :class:`TextEnv`, on TextWorld's PDDL engine and the real game files.

Task ids are trial folders relative to the game root (see
:class:`~worldevolver.evals.envs.alfworld.data.AlfworldGames`). Progress (``score``) is
by default the fraction of the PDDL goal's state conditions that hold, maximised over
the objects that could fulfil the goal
(:mod:`~worldevolver.evals.envs.alfworld.progress`; it can start above 0 when some
candidate already meets a condition, and it is 1.0 exactly when the game is won). With
``progress="binary"``, or for a goal that cannot be scored, it is 1.0 on a win, else 0.0.
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from typing import Any

from worldevolver.evals.envs.alfworld.commands import goal_from_observation, task_type_from_path, to_engine_command
from worldevolver.evals.envs.alfworld.data import AlfworldGames, resolve_games
from worldevolver.evals.envs.alfworld.progress import FlatGoal, goal_progress, load_goal
from worldevolver.evals.envs.base import EnvReset, EnvStep, TextEnv, validate_action
from worldevolver.evals.envs.errors import EnvNotResetError
from worldevolver.memory.parsers.alfworld import BANNER

EXPERTS = ("walkthrough", "planner")
PROGRESS_MODES = ("goal", "binary")
_BOOKKEEPING = frozenset({"checked", "not_atlocation"})
PLAN_MEMO_SIZE = 4096


class PlanMemo:
    """The planner's plans by (game, digest of the PDDL facts), shared by every env of a process.

    Fast Downward is deterministic, so a plan is a pure function of the game and the state:
    a memoised plan is the one the planner would return. Trials of a game start from the
    same state and mostly follow the same plan, and a long plan costs the planner tens of
    seconds (``pick_two_obj_and_place``), so a grid worker plans each state once.
    """

    def __init__(self, size: int = PLAN_MEMO_SIZE) -> None:
        self.size, self._plans = size, OrderedDict()

    def get(self, key: tuple) -> tuple[str, ...] | None:
        plan = self._plans.get(key)
        if plan is not None:
            self._plans.move_to_end(key)
        return plan

    def put(self, key: tuple, plan: tuple[str, ...]) -> None:
        self._plans[key] = plan
        if len(self._plans) > self.size:
            self._plans.popitem(last=False)


PLANS = PlanMemo()


def strip_banner(feedback: str) -> str:
    """Drop the TextWorld welcome banner from the first observation (as ReAct does)."""
    text = feedback.strip()
    if text.startswith(BANNER):
        text = text[len(BANNER) :].strip()
    return text


class AlfWorldEnv(TextEnv):
    """ALFWorld text games as a :class:`TextEnv`.

    Args:
        data_root: a game folder or ``alfworld-download`` tree; default ``$ALFWORLD_DATA``,
            else the packaged archive.
        expert: ``"walkthrough"`` (the plan stored in the game file) or ``"planner"``
            (Fast Downward replanning each step, as ``AlfredExpertType.PLANNER``; slower,
            memoised in :data:`PLANS`).
        progress: ``"goal"`` (fraction of goal conditions) or ``"binary"`` (win only).
    """

    name = "alfworld"

    def __init__(
        self, data_root: str | None = None, expert: str = "walkthrough", progress: str = "goal"
    ) -> None:
        if expert not in EXPERTS:
            raise ValueError(f"unknown ALFWorld expert {expert!r}; choose from {', '.join(EXPERTS)}")
        if progress not in PROGRESS_MODES:
            raise ValueError(f"unknown progress mode {progress!r}; choose from {', '.join(PROGRESS_MODES)}")
        self.expert = expert
        self.progress_mode = progress
        self._goal: FlatGoal | None = None
        self.games: AlfworldGames = resolve_games(data_root)
        self._env: Any = None
        self._gamefile: str | None = None
        self._state: Any = None
        self._task_id: str | None = None
        self._plan: tuple[str, ...] = ()

    def list_tasks(self, split: str) -> list[str]:
        """Sorted game ids of ``split`` (train, valid_seen, valid_unseen)."""
        return self.games.task_ids(split)

    def _open(self, gamefile: str) -> None:
        import textworld
        from alfworld.agents.environment.alfred_tw_env import AlfredDemangler, AlfredInfos

        if self._env is not None and self._gamefile == gamefile:
            return
        self._close_game()
        infos = textworld.EnvInfos(
            won=True, admissible_commands=True, facts=True, extras=["gamefile", "walkthrough"]
        )
        self._env = textworld.start(gamefile, infos, wrappers=[AlfredDemangler(shuffle=False), AlfredInfos])
        self._gamefile = gamefile

    def _replan(self) -> None:
        """The planner's plan from the current state (memoised; what ``policy_commands`` gives)."""
        facts = "\n".join(sorted(map(str, self._state["_facts"])))
        key = (self._gamefile, hashlib.blake2b(facts.encode(), digest_size=16).digest())
        plan = PLANS.get(key)
        if plan is None:
            engine = self._env.unwrapped  # TextWorld's PddlEnv: the call its _gather_infos makes
            plan = tuple(engine._pddl_state.replan(engine._entity_infos))
            PLANS.put(key, plan)
        self._plan = plan

    def reset(self, task: str) -> EnvReset:
        """Start the game ``task``; the observation is the room description and the task line.

        Raises:
            UnknownTaskError: no such game.
        """
        path = self.games.game_file(task)
        self._open(str(path))
        if self.progress_mode == "goal":
            self._goal = load_goal(json.loads(path.read_text()).get("pddl_problem", ""))
        self._state = self._env.reset()
        if self.expert == "planner":
            self._replan()
        self._task_id = str(task)
        observation = strip_banner(self._state.feedback)
        return EnvReset(
            env=self.name,
            task_id=self._task_id,
            task_type=task_type_from_path(self._task_id),
            goal=goal_from_observation(observation),
            observation=observation,
            admissible_actions=self.admissible_actions(),
            expert_plan=self.expert_plan(),
            expert_replans=self.expert == "planner",
        )

    def _require_episode(self) -> None:
        if self._state is None:
            raise EnvNotResetError("call reset(task) first")

    def step(self, action: str) -> EnvStep:
        """Apply ``action`` (``put X in/on Y`` is accepted for ``move X to Y``)."""
        self._require_episode()
        command = to_engine_command(validate_action(action))
        self._state, _score, done = self._env.step(command)
        if self.expert == "planner":
            self._replan()
        won = bool(self._state["won"])
        return EnvStep(
            action=command,
            observation=self._state.feedback.strip(),
            score=1.0 if won else min(self.progress(), 0.99),
            reward=1.0 if won else 0.0,
            done=bool(done),
            won=won,
            admissible_actions=self.admissible_actions(),
            expert_plan=self.expert_plan() if self.expert == "planner" else None,
        )

    def progress(self) -> float:
        """Task progress in [0, 1] now (see the module docstring)."""
        self._require_episode()
        if self._state["won"]:
            return 1.0
        if self.progress_mode == "binary" or self._goal is None:
            return 0.0
        value = goal_progress(self._goal, self._state["facts"] or [])
        return 0.0 if value is None else value

    def admissible_actions(self) -> list[str]:
        """The engine's admissible commands (``move X to Y`` form)."""
        self._require_episode()
        return list(self._state["admissible_commands"] or [])

    def holding(self) -> list[str]:
        """Names of the objects the agent holds, from the PDDL facts."""
        self._require_episode()
        return sorted(f.arguments[1].name for f in self._state["facts"] or [] if f.name == "holds")

    def entity_names(self) -> set[str]:
        """Names of every object and receptacle in the game (``"alarmclock 2"``, ``"desk 1"``)."""
        self._require_episode()
        return {
            arg.name
            for fact in self._state["facts"] or []
            for arg in fact.arguments
            if arg.type in ("object", "receptacle")
        }

    def inventory(self) -> str:
        """The inventory in the engine's wording, derived from the facts (spends no step)."""
        held = self.holding()
        if not held:
            return "You are not carrying anything."
        return "You are carrying: " + ", ".join(f"a {name}" for name in held) + "."

    def walkthrough(self) -> list[str]:
        """The optimal plan stored in the game file, from the initial state."""
        self._require_episode()
        return list(self._state.get("extra.walkthrough") or [])

    def expert_plan(self) -> list[str]:
        """Walkthrough expert: the stored plan from the start; planner: a plan from now."""
        self._require_episode()
        if self.expert == "planner":
            return list(self._plan)
        return self.walkthrough()

    def facts(self) -> frozenset[str]:
        """The current PDDL facts as strings, without the engine's bookkeeping predicates.

        ``checked`` (set by look/examine/inventory) and ``not_atlocation`` (left behind by
        ``go to``) are dropped, so two states compare equal when the world is the same.
        """
        self._require_episode()
        return frozenset(str(f) for f in self._state["facts"] or [] if f.name not in _BOOKKEEPING)

    def _close_game(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env = self._gamefile = self._state = None

    def close(self) -> None:
        """Close the current game (idempotent)."""
        self._close_game()
        self._task_id = None
