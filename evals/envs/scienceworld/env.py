"""ScienceWorld behind :class:`TextEnv`, through the ``scienceworld`` package.

Task ids are ``"<task-name>:<variation>"`` (e.g. ``"boil:14"``). Every episode runs in a JVM
that has loaded its task with the gold path and nothing before (:mod:`.jvm`: a world depends on
its JVM's history), prepared in the background while the previous episode runs; catalogue
queries use the current JVM.
"""

from __future__ import annotations

import shutil
from typing import Any

from worldevolver.evals.envs.base import EnvReset, EnvStep, TextEnv, validate_action
from worldevolver.evals.envs.errors import (
    EnvNotResetError,
    JavaNotFoundError,
    UnknownTaskError,
    UnknownVariationError,
)
from worldevolver.evals.envs.scienceworld.jvm import EpisodeSimulators, close_simulator, launch_simulator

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
    """

    name = "scienceworld"

    def __init__(self, simplifications: str = "", step_limit: int = 100) -> None:
        if shutil.which("java") is None:
            raise JavaNotFoundError("ScienceWorld needs a Java runtime (java on PATH); install Java 17")
        self.simplifications = (
            AGENTBOARD_SIMPLIFICATIONS if simplifications == "agentboard" else simplifications
        )
        self._sim = launch_simulator(step_limit)  # serves the catalogue until the first episode
        self._simulators = EpisodeSimulators(step_limit)
        self._task_names: list[str] = list(self._sim.get_task_names())
        self._max_variations: dict[str, int] = {}
        self._variations: dict[str, dict[str, list[int]]] = {}
        self._current: tuple[str, int] | None = None
        self._valid: list[str] = []
        self._gold: list[str] = []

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
        if name not in self._max_variations:
            self._max_variations[name] = int(self._sim.get_max_variations(name))
        n_var = self._max_variations[name]
        if not 0 <= var < n_var:
            raise UnknownVariationError(f"{name!r} has variations 0..{n_var - 1}, got {var}")
        simpl = simplifications_for(name, self.simplifications)
        sim = self._simulators.load((name, var, simpl))
        close_simulator(self._sim)
        self._sim = sim
        observation, info = sim.reset()
        self._current = (name, var)
        self._valid = list(info.get("valid", []))
        self._gold = list(sim.get_gold_action_sequence())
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

        It is generated when the episode's fresh JVM loads the task, so it is a function of
        the task, like the episode's world (see :mod:`.jvm`).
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
        """Shut the JVMs down (idempotent)."""
        sim, self._sim = getattr(self, "_sim", None), None
        if sim is not None:
            close_simulator(sim)
        simulators = getattr(self, "_simulators", None)
        if simulators is not None:
            simulators.close()
        self._current = None
