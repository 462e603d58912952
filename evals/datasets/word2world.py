"""The Word2World transition format: loader, writer and typed steps.

A file is a JSON list of records ``{"id", "messages": [system, user, assistant, ...], ...}``.
The system message holds the initial observation after
``# User Environment Information (Displayed to User)``, optionally preceded by a
privileged ``# Environment Information (Only visible to Assistant)`` section. Each user
turn is an action, each assistant turn the real next observation. Extra record keys
(this project writes ``"env"``, ``"task"``, ``"task_type"``) are kept verbatim, so a
load/write round trip is lossless. The privileged section never reaches a
:class:`TransitionStep`.

The task goal. Real Word2World files carry no ``"task"`` key: the goal is inside the first
observation, as the simulators print it (:func:`goal_from_observation`): ALFWorld's
``Your task is to: <goal>`` (the goal is the text after the marker, as ALFWorld's own
``goal`` is), ScienceWorld's and TextWorld's ``Your task is to <...>`` (the goal is that whole
sentence, as ScienceWorld's task description is). A ``"task"`` key, when present and non-empty,
wins; every :class:`TransitionStep` carries it as ``goal``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

USER_HEADER = "# User Environment Information (Displayed to User)"
PRIVILEGED_HEADER = "# Environment Information (Only visible to Assistant)"
GOAL_MARKERS: dict[str, tuple[str, bool]] = {
    # environment -> (the marker its first observation prints, whether the goal keeps the marker)
    "alfworld": ("Your task is to: ", False),
    "scienceworld": ("Your task is to ", True),
    "textworld": ("Your task is to ", True),
}


def goal_from_observation(observation: str, env: str = "") -> str:
    """The task goal written in a first observation ("" when it holds none).

    Args:
        observation: the observation before the first action.
        env: the environment's name; unknown or empty: ALFWorld's form ``Your task is to: `` is tried
            first, then the plain ``Your task is to `` sentence.

    The goal runs from the marker to the end of its line (ALFWorld: the text after ``: ``; the
    other environments: the whole ``Your task is to …`` sentence, marker included).
    """
    forms = [GOAL_MARKERS[env]] if env in GOAL_MARKERS else [GOAL_MARKERS["alfworld"], GOAL_MARKERS["scienceworld"]]
    for marker, keep in forms:
        start = observation.rfind(marker)
        if start < 0:
            continue
        line = observation[start:].split("\n", 1)[0]
        goal = (line if keep else line[len(marker):]).strip()
        if goal and goal != marker.strip():
            return goal
    return ""


class Word2WorldError(ValueError):
    """The file is missing, not a JSON list, holds no usable record, or repeats a trajectory id."""


class Message(BaseModel):
    """One chat message; unknown keys are kept."""

    model_config = ConfigDict(extra="allow", frozen=True)

    role: str
    content: str


class Turn(BaseModel):
    """An observation and the action taken in it."""

    model_config = ConfigDict(frozen=True)

    observation: str
    action: str


class TransitionStep(BaseModel):
    """One transition ``(o_t, a_t) -> o_{t+1}`` with the history before it."""

    model_config = ConfigDict(frozen=True)

    trajectory_id: str
    step: int
    env: str
    goal: str = Field(description="the task goal: the record's \"task\" key, else parsed from the first observation")
    task_type: str
    observation: str = Field(description="o_t, what the agent saw before acting")
    history: list[Turn] = Field(description="(o_i, a_i) for i < t")
    action: str
    next_observation: str = Field(description="the simulator's real reply o_{t+1}")


def split_system(content: str) -> tuple[str | None, str]:
    """(privileged text or None, initial observation) of a system message.

    The sections must come in the schema's order: an optional privileged section first, then the
    user section, which runs to the end. With a privileged section, the observation starts after
    the *last* user-information header, so privileged text that happens to hold the header string
    stays privileged (at worst an observation holding it loses its head to the privileged side,
    never the other way round).

    Raises:
        ValueError: the user-information header is missing, the privileged header comes after the
            user header (sections out of order), or the user section holds the privileged header
            (its text would reach every world model's first observation).
    """
    user_at = content.find(USER_HEADER)
    if user_at < 0:
        raise ValueError(f"system message has no {USER_HEADER!r} header")
    privileged_at = content.find(PRIVILEGED_HEADER)
    if privileged_at < 0:
        observation, privileged = content[user_at + len(USER_HEADER):], None
    elif privileged_at > user_at:
        raise ValueError(f"system message puts the {PRIVILEGED_HEADER!r} section after the user section "
                         "(sections out of order: the privileged section must come first)")
    else:
        head, _, observation = content.rpartition(USER_HEADER)
        privileged = head.split(PRIVILEGED_HEADER, 1)[1].strip()
    if PRIVILEGED_HEADER in observation:
        raise ValueError(f"system message's user section holds the {PRIVILEGED_HEADER!r} header "
                         "(privileged text would reach the first observation)")
    return privileged, observation[1:] if observation.startswith("\n") else observation


def system_content(observation: str, privileged: str | None = None) -> str:
    """Build a system message from the initial observation (and a privileged section)."""
    parts = [f"{PRIVILEGED_HEADER}\n{privileged}\n\n"] if privileged else []
    parts.append(f"{USER_HEADER}\n{observation}")
    return "".join(parts)


class Trajectory(BaseModel):
    """One Word2World record; ``extra`` holds every key besides ``id`` and ``messages``."""

    model_config = ConfigDict(frozen=True)

    id: str
    messages: list[Message]
    extra: dict[str, Any] = Field(default_factory=dict)

    @classmethod
    def from_turns(
        cls,
        traj_id: str,
        initial_observation: str,
        transitions: Iterable[tuple[str, str]],
        *,
        env: str = "",
        task: str = "",
        task_type: str = "",
        privileged: str | None = None,
        **extra: Any,
    ) -> Trajectory:
        """Build a record from the first observation and ``(action, next observation)`` pairs."""
        messages = [Message(role="system", content=system_content(initial_observation, privileged))]
        for action, observation in transitions:
            messages.append(Message(role="user", content=action))
            messages.append(Message(role="assistant", content=observation))
        meta = {"env": env, "task": task, "task_type": task_type, **extra}
        return cls(id=traj_id, messages=messages, extra=meta)

    @property
    def initial_observation(self) -> str:
        """The observation before the first action (privileged text removed)."""
        return split_system(self.messages[0].content)[1]

    @property
    def privileged(self) -> str | None:
        """The assistant-only section of the system message, if any."""
        return split_system(self.messages[0].content)[0]

    @property
    def actions(self) -> list[str]:
        """User turns, in order."""
        return [m.content for m in self.messages[1::2]]

    @property
    def observations(self) -> list[str]:
        """o_0 .. o_T: the initial observation, then every assistant turn."""
        return [self.initial_observation] + [m.content for m in self.messages[2::2]]

    def __len__(self) -> int:
        return (len(self.messages) - 1) // 2

    def goal(self, env: str = "") -> str:
        """The task goal: the ``"task"`` key, else the one written in the first observation (env: the file's)."""
        task = str(self.extra.get("task") or "")
        if task.strip():
            return task
        return goal_from_observation(self.initial_observation, env or str(self.extra.get("env") or ""))

    def steps(self, env: str = "") -> Iterator[TransitionStep]:
        """Typed transitions; the privileged section is never included.

        Args:
            env: the environment the file comes from (for the goal's form when the record names none).
        """
        obs, acts = self.observations, self.actions
        env_key, task_type = str(self.extra.get("env", "")), str(self.extra.get("task_type", ""))
        goal = self.goal(env)
        for t, action in enumerate(acts):
            yield TransitionStep(
                trajectory_id=self.id,
                step=t,
                env=env_key,
                goal=goal,
                task_type=task_type,
                observation=obs[t],
                history=[Turn(observation=obs[i], action=acts[i]) for i in range(t)],
                action=action,
                next_observation=obs[t + 1],
            )

    def to_record(self) -> dict[str, Any]:
        """The JSON record: ``id``, ``messages``, then the extra keys."""
        return {
            "id": self.id,
            "messages": [m.model_dump() for m in self.messages],
            **self.extra,
        }


class LoadResult(BaseModel):
    """Trajectories that parsed, and ``(index, reason)`` for every skipped record."""

    model_config = ConfigDict(frozen=True)

    trajectories: list[Trajectory]
    skipped: list[tuple[int, str]] = Field(default_factory=list)

    def steps(self, env: str = "") -> Iterator[TransitionStep]:
        """Every transition of every trajectory (``env``: see :meth:`Trajectory.steps`)."""
        for trajectory in self.trajectories:
            yield from trajectory.steps(env)

    @property
    def n_steps(self) -> int:
        """Number of transitions."""
        return sum(len(t) for t in self.trajectories)


def _problem(record: Any) -> str | None:
    """Why ``record`` is malformed, or None."""
    if not isinstance(record, dict):
        return f"record is a {type(record).__name__}, not an object"
    if not isinstance(record.get("id"), str) or not record["id"]:
        return "missing or non-string 'id'"
    messages = record.get("messages")
    if not isinstance(messages, list) or not messages:
        return "missing or empty 'messages' list"
    for i, msg in enumerate(messages):
        if not isinstance(msg, dict) or not isinstance(msg.get("content"), str):
            return f"message {i} is not an object with a string 'content'"
        expected = "system" if i == 0 else ("user" if i % 2 else "assistant")
        if msg.get("role") != expected:
            return f"message {i} has role {msg.get('role')!r}, expected {expected!r}"
    if len(messages) % 2 == 0:
        return "last user turn (action) has no assistant turn (observation)"
    try:
        split_system(messages[0]["content"])
    except ValueError as exc:
        return f"trajectory {record['id']!r}: {exc}"
    return None


def parse_record(record: Any) -> Trajectory:
    """One record as a :class:`Trajectory`.

    Raises:
        ValueError: the record is malformed (the message says why).
    """
    problem = _problem(record)
    if problem:
        raise ValueError(problem)
    extra = {k: v for k, v in record.items() if k not in ("id", "messages")}
    try:
        return Trajectory(id=record["id"], messages=record["messages"], extra=extra)
    except ValidationError as exc:  # pragma: no cover - _problem covers the schema
        raise ValueError(str(exc)) from exc


def parse_records(records: list[Any]) -> LoadResult:
    """Parse records, skipping malformed ones with their index and reason."""
    good: list[Trajectory] = []
    skipped: list[tuple[int, str]] = []
    for index, record in enumerate(records):
        try:
            good.append(parse_record(record))
        except ValueError as exc:
            skipped.append((index, str(exc)))
    return LoadResult(trajectories=good, skipped=skipped)


def load_word2world(path: str | Path) -> LoadResult:
    """Load a Word2World JSON file.

    Raises:
        Word2WorldError: the file is missing, not JSON, not a JSON list, empty, has no well-formed
            record, or holds two records with one trajectory id.
    """
    path = Path(path)
    if not path.is_file():
        raise Word2WorldError(f"Word2World file not found: {path}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise Word2WorldError(f"{path} is not valid JSON: {exc}") from exc
    if not isinstance(data, list):
        raise Word2WorldError(f"{path} holds a JSON {type(data).__name__}, expected a list of records")
    if not data:
        raise Word2WorldError(f"{path} holds no records (an empty list)")
    result = parse_records(data)
    if not result.trajectories:
        first = "; ".join(f"record {i}: {why}" for i, why in result.skipped[:3])
        raise Word2WorldError(f"{path}: none of its {len(data)} record(s) is well-formed ({first})")
    seen: dict[str, int] = {}
    for index, record in enumerate(data):
        if isinstance(record, dict) and isinstance(record.get("id"), str) and not _problem(record):
            if record["id"] in seen:
                raise Word2WorldError(f"{path}: trajectory id {record['id']!r} is used by records {seen[record['id']]} "
                                      f"and {index}; ids must be unique")
            seen[record["id"]] = index
    return result


def dump_word2world(trajectories: Iterable[Trajectory]) -> str:
    """The JSON text of ``trajectories`` (indented, UTF-8, stable key order)."""
    return json.dumps([t.to_record() for t in trajectories], ensure_ascii=False, indent=1) + "\n"


def write_word2world(path: str | Path, trajectories: Iterable[Trajectory]) -> Path:
    """Write ``trajectories`` to ``path`` (parents created) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dump_word2world(trajectories), encoding="utf-8")
    return path
