"""Typed, logged records of prediction runs, and crash-safe JSONL I/O (JSON files: :mod:`worldevolver.memory.store`)."""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, ValidationError

from worldevolver.memory.store import append_durable
from worldevolver.programs.base import Foresight, UpdateReport

TRANSITIONS = "transitions.jsonl"
"""A prediction run's record file: one :class:`TransitionRecord` per line."""


class TransitionRecord(BaseModel):
    """One evaluated transition of a ``predict`` run (one JSON line of ``transitions.jsonl``).

    It nests what the world model returned (its :class:`~worldevolver.programs.base.Foresight`, whose
    grounding keeps the top-1 retrieved transition) and what the memory update did and cost (its
    :class:`~worldevolver.programs.base.UpdateReport`), and scores the prediction against the real
    next observation.
    """

    index: int = Field(description="position in deployment order")
    trajectory_id: str
    step: int
    task_type: str = ""
    goal: str = Field("", description="the task goal the agent was after (the world model's \"Task goal:\")")
    action: str
    next_observation: str = Field(description="the real next observation (what the prediction is scored against)")
    foresight: Foresight
    exact_match: bool
    token_f1: float
    update: UpdateReport = Field(default_factory=UpdateReport, description="the memory update's (factorizer, "
                                                                             "critic)")


def counts_as_failure(record: TransitionRecord) -> bool:
    """A failed prediction that stops a run (N in a row) and makes the exit code 1.

    A method that asked no model and had nothing to answer (retrieval-copy's "no episodic match")
    abstained: its record is ``failed`` but nothing went wrong, so it does not count.
    """
    return record.foresight.failed and record.foresight.usage.llm_calls > 0


def read_jsonl(path: str | Path, model: type[BaseModel] = TransitionRecord) -> tuple[list[Any], int]:
    """Records of a JSONL file, stopping at the first unreadable line.

    Returns:
        (records, good_bytes): the parsed records and the byte length of the valid prefix, so a
        caller can truncate a file whose last line a crash left half-written.
    """
    p = Path(path)
    if not p.exists():
        return [], 0
    records: list[Any] = []
    good = 0
    with p.open("rb") as handle:
        for raw in handle:
            if not raw.endswith(b"\n"):
                break
            try:
                records.append(model.model_validate(json.loads(raw)))
            except (json.JSONDecodeError, ValidationError, UnicodeDecodeError):
                break
            good += len(raw)
    return records, good


class RecordsMark(BaseModel):
    """Where a checkpoint left one JSONL file: its record count, byte length and the SHA-256 of those bytes."""

    count: int = Field(0, ge=0)
    bytes: int = Field(0, ge=0)
    sha256: str = hashlib.sha256().hexdigest()


class RecordsMismatchError(ValueError):
    """A JSONL file does not hold what its checkpoint says (one line, naming the file)."""


def read_checkpointed(path: str | Path, model: type[BaseModel], mark: RecordsMark) -> tuple[list[Any], Any]:
    """The records a checkpoint counted in ``path``, verified, and the running hash of their bytes.

    The file may be longer (lines written after the checkpoint: a crash's uncommitted tail, cut by
    the next :class:`JsonlWriter`), never shorter or different. Records with an ``index`` field
    must be numbered 0, 1, ... in order.

    Raises:
        RecordsMismatchError: the file is shorter than the checkpoint, its checkpointed bytes changed,
            or they do not parse into ``count`` records.
    """
    p = Path(path)
    size = p.stat().st_size if p.exists() else 0
    if size < mark.bytes:
        raise RecordsMismatchError(f"{p} is shorter than its checkpoint ({size} < {mark.bytes} bytes, "
                                   f"{mark.count} record(s)): it was truncated or replaced")
    with p.open("rb") if p.exists() else _empty() as handle:
        raw = handle.read(mark.bytes)
    hasher = hashlib.sha256(raw)
    if hasher.hexdigest() != mark.sha256:
        raise RecordsMismatchError(f"{p} does not match its checkpoint (the SHA-256 of its first {mark.bytes} "
                                   f"bytes differs): its first {mark.count} record(s) were changed")
    records: list[Any] = []
    for number, line in enumerate(raw.splitlines(keepends=True), start=1):
        try:
            if not line.endswith(b"\n"):
                raise ValueError("no line end")
            records.append(model.model_validate_json(line))
        except ValueError as exc:
            raise RecordsMismatchError(f"{p}: line {number} is not a {model.__name__}") from exc
    if len(records) != mark.count:
        raise RecordsMismatchError(f"{p} holds {len(records)} record(s) in its first {mark.bytes} bytes, "
                                   f"its checkpoint says {mark.count}")
    if "index" in model.model_fields:
        wrong = next((i for i, r in enumerate(records) if r.index != i), None)
        if wrong is not None:
            raise RecordsMismatchError(f"{p}: record {wrong} has index {records[wrong].index}, expected {wrong}")
    return records, hasher


def _empty() -> io.BytesIO:
    return io.BytesIO(b"")


class JsonlWriter:
    """Append-only JSONL writer that flushes and fsyncs every line, and knows its :class:`RecordsMark`.

    Args:
        path: the file (created, with its folder, if missing).
        truncate_to: cut the file back to this many bytes first (a checkpoint's byte length; None: keep).
        count, hasher: the records and running SHA-256 of the first ``truncate_to`` bytes (a resumed
            file, from :func:`read_checkpointed`); default: an empty start.
    """

    def __init__(self, path: str | Path, truncate_to: int | None = None, *, count: int = 0, hasher: Any = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.handle = self.path.open("ab")
        if truncate_to is not None:
            self.handle.truncate(truncate_to)
            self.handle.seek(truncate_to)
        self.count = count
        self.hasher = hasher if hasher is not None else hashlib.sha256()

    def write(self, record: BaseModel) -> None:
        data = (record.model_dump_json() + "\n").encode("utf-8")
        append_durable(self.handle, data, self.path.name)
        self.count += 1
        self.hasher.update(data)

    def tell(self) -> int:
        """Bytes written so far (the offset a checkpoint stores to truncate back to)."""
        return self.handle.tell()

    def mark(self) -> RecordsMark:
        """The count, byte length and hash of everything written (what a checkpoint stores)."""
        return RecordsMark(count=self.count, bytes=self.tell(), sha256=self.hasher.hexdigest())

    def close(self) -> None:
        self.handle.close()

    def __enter__(self) -> JsonlWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
