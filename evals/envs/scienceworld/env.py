"""ScienceWorld behind :class:`TextEnv`, through the ``scienceworld`` package.

Task ids are ``"<task-name>:<variation>"`` (e.g. ``"boil:14"``). One simulator (a JVM,
about 1.3 s to start) is kept per object and reused across resets. Gold paths are
generated once per task and object (see :meth:`ScienceWorldTextEnv.expert_plan`).
"""

from __future__ import annotations

import contextlib
import shutil
from typing import Any

from worldevolver.evals.envs.base import EnvReset, EnvStep, TextEnv, validate_action
from worldevolver.evals.envs.errors import (
    EnvNotResetError,
    JavaNotFoundError,
    UnknownTaskError,
    UnknownVariationError,
)

SPLITS = ("train", "dev", "test")
AGENTBOARD_SIMPLIFICATIONS = "selfWateringFlowerPots,openContainers,openDoors,noElectricalAction"
_ELECTRICAL_MARKERS = ("power-component", "conductivity")  # the simulator's own test


def is_electrical_task(task_name: str) -> bool:
    """True for tasks on which the simulator refuses ``noElectricalAction``."""
    return any(marker in task_name for marker in _ELECTRICAL_MARKERS)


def simplifications_for(task_name: str, simplifications: str) -> str:
    """``simplifications`` with ``noElectricalAction`` dropped where the task needs electricity."""
    parts = [p for p in simplifications.split(",") if p]
    if is_electrical_task(task_name):
        parts = [p for p in parts if p != "noElectricalAction"]
    return ",".join(parts)


def parse_task_id(task: str) -> tuple[str, int]:
    """Split ``"boil:14"`` into ``("boil", 14)``.

    Raises:
        UnknownTaskError: the id has no ``:<int>`` variation suffix.
    """
    name, sep, var = str(task).rpartition(":")
    if not sep or not name or not var.lstrip("-").isdigit():
        raise UnknownTaskError(f"ScienceWorld task id must look like 'boil:14', got {task!r}")
    return name, int(var)


def task_id(task_name: str, variation: int) -> str:
    """The task id of one variation."""
    return f"{task_name}:{variation}"


class ScienceWorldTextEnv(TextEnv):
    """ScienceWorld tasks as a :class:`TextEnv`.

    Args:
        simplifications: comma-separated simplification string; ``"agentboard"`` means
            :data:`AGENTBOARD_SIMPLIFICATIONS`. ``noElectricalAction`` is dropped on
            electrical tasks, which the simulator would otherwise refuse.
        step_limit: the simulator's episode step limit.
        gold_path: ask the simulator for its gold action sequence at every reset.
    """

    name = "scienceworld"

    def __init__(self, simplifications: str = "", step_limit: int = 100, gold_path: bool = True) -> None:
        if shutil.which("java") is None:
            raise JavaNotFoundError("ScienceWorld needs a Java runtime (java on PATH); install Java 17")
        from scienceworld import ScienceWorldEnv

        self.simplifications = (
            AGENTBOARD_SIMPLIFICATIONS if simplifications == "agentboard" else simplifications
        )
        self.gold_path = gold_path
        self._sim = ScienceWorldEnv("", envStepLimit=step_limit)
        self._task_names: list[str] = list(self._sim.get_task_names())
        self._variations: dict[str, dict[str, list[int]]] = {}
        self._current: tuple[str, int] | None = None
        self._valid: list[str] = []
        self._gold: list[str] = []
        self._gold_cache: dict[str, list[str]] = {}

    # -- task catalogue -------------------------------------------------------------------
    def task_names(self) -> list[str]:
        """The 30 task names."""
        return list(self._task_names)

    def _check_name(self, task_name: str) -> None:
        if task_name not in self._task_names:
            raise UnknownTaskError(
                f"unknown ScienceWorld task {task_name!r}; known: {', '.join(self._task_names)}"
            )

    def variations(self, task_name: str, split: str) -> list[int]:
        """Variation indices of ``task_name`` in ``split`` (train, dev or test)."""
        self._check_name(task_name)
        if split not in SPLITS:
            raise UnknownTaskError(f"unknown ScienceWorld split {split!r}; known: {', '.join(SPLITS)}")
        if task_name not in self._variations:
            self._sim.load(task_name, 0, "", generateGoldPath=False)
            self._current = None
            self._variations[task_name] = {
                "train": sorted(self._sim.get_variations_train()),
                "dev": sorted(self._sim.get_variations_dev()),
                "test": sorted(self._sim.get_variations_test()),
            }
        return list(self._variations[task_name][split])

    def list_tasks(self, split: str) -> list[str]:
        """All ``"<task>:<variation>"`` ids of ``split``, task by task."""
        return [task_id(n, v) for n in self._task_names for v in self.variations(n, split)]

    # -- episode --------------------------------------------------------------------------
    def reset(self, task: str) -> EnvReset:
        """Load ``task`` (``"boil:14"``) and return the first observation.

        Raises:
            UnknownTaskError: unknown task name.
            UnknownVariationError: variation outside ``0 .. max_variations - 1``.
        """
        name, var = parse_task_id(task)
        self._check_name(name)
        n_var = int(self._sim.get_max_variations(name))
        if not 0 <= var < n_var:
            raise UnknownVariationError(f"{name!r} has variations 0..{n_var - 1}, got {var}")
        simpl = simplifications_for(name, self.simplifications)
        key = f"{task_id(name, var)}|{simpl}"
        generate = self.gold_path and key not in self._gold_cache
        self._sim.load(name, var, simpl, generateGoldPath=generate)
        observation, info = self._sim.reset()
        self._current = (name, var)
        self._valid = list(info.get("valid", []))
        if generate:
            self._gold_cache[key] = list(self._sim.get_gold_action_sequence())
        self._gold = list(self._gold_cache.get(key, [])) if self.gold_path else []
        return EnvReset(
            env=self.name,
            task_id=task_id(name, var),
            task_type=name,
            goal=str(self._sim.get_task_description()),
            observation=str(observation),
            admissible_actions=list(self._valid),
            expert_plan=list(self._gold),
        )

    def _require_episode(self) -> None:
        if self._current is None:
            raise EnvNotResetError("call reset(task) first")

    def step(self, action: str) -> EnvStep:
        """Apply ``action``; ``score`` is the simulator's score / 100, clipped to [0, 1]."""
        self._require_episode()
        text = validate_action(action)
        observation, reward, done, info = self._sim.step(text)
        self._valid = list(info.get("valid", []))
        raw_score = int(info.get("score", 0))
        return EnvStep(
            action=text,
            observation=str(observation),
            score=min(max(raw_score / 100.0, 0.0), 1.0),
            reward=float(reward) / 100.0,
            done=bool(done),
            won=raw_score >= 100,
            admissible_actions=list(self._valid),
        )

    def admissible_actions(self) -> list[str]:
        """The simulator's valid action-object combinations in the current state."""
        self._require_episode()
        return list(self._valid)

    def inventory(self) -> str:
        """The inventory text (a free action: it spends no step)."""
        self._require_episode()
        return str(self._sim.inventory()).strip()

    def expert_plan(self) -> list[str]:
        """The simulator's gold action sequence from the start of the episode.

        The simulator's gold-path generator draws from a JVM-wide random state, so the
        path it returns for a variation depends on what the JVM did before (the world's
        dynamics do not). The first path generated for a task is therefore cached on this
        object and reused by later resets, which keeps one object's plans stable.
        """
        self._require_episode()
        return list(self._gold)

    def info(self) -> dict[str, Any]:
        """Current task name, variation and simplifications in use."""
        self._require_episode()
        assert self._current is not None
        return {
            "task_name": self._current[0],
            "variation": self._current[1],
            "simplifications": simplifications_for(self._current[0], self.simplifications),
        }

    def close(self) -> None:
        """Shut the JVM down (idempotent)."""
        sim, self._sim = getattr(self, "_sim", None), None
        if sim is not None:
            with contextlib.suppress(Exception):  # closing a dead gateway must not raise
                sim.close()
        self._current = None
