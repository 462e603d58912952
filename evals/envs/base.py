"""The typed text-environment interface every simulator adapter implements."""

from __future__ import annotations

from abc import ABC, abstractmethod
from types import TracebackType

from pydantic import BaseModel, ConfigDict, Field

from worldevolver.evals.envs.errors import InvalidActionError

MAX_ACTION_CHARS = 300
REJECTIONS = ("Nothing happens.", "No known action matches that input.", "Unknown action.", "Ambiguous request")
"""Observation prefixes with which ALFWorld or ScienceWorld refuses an action (both specs use the whole list)."""


class EnvReset(BaseModel):
    """What an agent sees when an episode starts."""

    model_config = ConfigDict(frozen=True)

    env: str
    task_id: str
    task_type: str
    goal: str
    observation: str
    admissible_actions: list[str] = Field(default_factory=list)
    expert_plan: list[str] = Field(default_factory=list, description="the expert's plan from the start state")
    expert_replans: bool = Field(False, description="each step's reply carries a fresh plan from its state")


class EnvStep(BaseModel):
    """The simulator's reply to one action."""

    model_config = ConfigDict(frozen=True)

    action: str
    observation: str
    score: float = Field(ge=0.0, le=1.0, description="task progress in [0, 1]")
    reward: float
    done: bool
    won: bool
    admissible_actions: list[str] = Field(default_factory=list)
    expert_plan: list[str] | None = Field(None, description="a fresh expert plan from this state (re-planning envs)")


def validate_action(action: object) -> str:
    """Return ``action`` stripped, or raise :class:`InvalidActionError`.

    Raises:
        InvalidActionError: not a string, empty/blank, or longer than ``MAX_ACTION_CHARS``.
    """
    if not isinstance(action, str):
        raise InvalidActionError(f"action must be a str, got {type(action).__name__}")
    text = action.strip()
    if not text:
        raise InvalidActionError("action is empty")
    if len(text) > MAX_ACTION_CHARS:
        raise InvalidActionError(f"action is {len(text)} characters long (limit {MAX_ACTION_CHARS})")
    return text


class TextEnv(ABC):
    """A text simulator: reset to a task, step with action strings.

    Subclasses keep one simulator per object and reuse it across resets.
    Usable as a context manager (``close`` on exit).
    """

    name: str = ""

    @abstractmethod
    def list_tasks(self, split: str) -> list[str]:
        """Task ids of ``split``, in a fixed order."""

    @abstractmethod
    def reset(self, task: str) -> EnvReset:
        """Start an episode of ``task`` (a task id from :meth:`list_tasks`)."""

    @abstractmethod
    def step(self, action: str) -> EnvStep:
        """Apply one action and return the simulator's reply."""

    @abstractmethod
    def admissible_actions(self) -> list[str]:
        """Actions the simulator accepts in the current state."""

    @abstractmethod
    def expert_plan(self) -> list[str]:
        """The simulator's expert plan for the current episode (empty if it has none)."""

    @abstractmethod
    def close(self) -> None:
        """Release the simulator."""

    def __enter__(self) -> TextEnv:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
