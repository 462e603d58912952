"""Typed, logged records of prediction runs, and crash-safe JSONL I/O (JSON files: :mod:`worldevolver.memory.store`)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, ValidationError

from worldevolver.lm.usage import Usage


class TransitionRecord(BaseModel):
    """One evaluated transition of a ``predict`` run (one JSON line of ``transitions.jsonl``)."""

    index: int = Field(description="position in deployment order")
    trajectory_id: str
    step: int
    task_type: str = ""
    action: str
    prediction: str
    gold: str
    exact_match: bool
    token_f1: float
    confidence: float | None = None
    mean_logprob: float | None = None
    confidence_source: str = "unavailable"
    visible: bool = True
    usage: Usage = Field(default_factory=Usage, description="the prediction's LLM calls, tokens and wall time")
    update_usage: Usage = Field(default_factory=Usage, description="the memory update's (factorizer, critic)")
    retrieval_ms: float = 0.0
    retrieved: list[str] = Field(default_factory=list, description="provenance id of the top-1 retrieved transition")
    retrieved_next: list[str] = Field(default_factory=list)
    rule_keys: list[str] = Field(default_factory=list)
    mismatch: bool | None = None
    critic_ran: bool = False
    failed: bool = False
    failure: str | None = None
    update_failures: list[str] = Field(default_factory=list)
    extra: dict[str, Any] = Field(default_factory=dict)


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


class JsonlWriter:
    """Append-only JSONL writer that flushes and fsyncs every line."""

    def __init__(self, path: str | Path, truncate_to: int | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.handle = self.path.open("ab")
        if truncate_to is not None:
            self.handle.truncate(truncate_to)
            self.handle.seek(truncate_to)

    def write(self, record: BaseModel) -> None:
        self.handle.write((record.model_dump_json() + "\n").encode("utf-8"))
        self.handle.flush()
        os.fsync(self.handle.fileno())

    def tell(self) -> int:
        """Bytes written so far (the offset a checkpoint stores to truncate back to)."""
        return self.handle.tell()

    def close(self) -> None:
        self.handle.close()

    def __enter__(self) -> JsonlWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
