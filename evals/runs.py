"""Resumable run folders, shared by the prediction and the planning runner.

A run folder holds JSONL record files that grow one line at a time (``transitions.jsonl``,
``steps.jsonl``, ``trials.jsonl``), the world model's memory files (``episodic.json``,
``semantic.json``), a checkpoint ``state.json`` and, at the end, ``summary.json``.

Resuming: a runner reads :meth:`RunDir.read_state`, keeps the records the checkpoint counted
(:meth:`RunDir.read_records`), opens each JSONL file truncated to the byte offset the checkpoint
stored (:meth:`RunDir.writer`, which also drops a line a crash left half-written) and reloads the
memories (:meth:`RunDir.load_memories`). After each completed unit of work it calls
:meth:`RunDir.checkpoint`: memories first, then ``state.json``. Every JSON file is written with
the package's one atomic writer (:func:`~worldevolver.memory.store.write_json_atomic`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from worldevolver.evals.records import JsonlWriter, read_jsonl
from worldevolver.memory.store import write_json_atomic

STATE_FILE = "state.json"
SUMMARY_FILE = "summary.json"


class RunDir:
    """One run folder (created if missing).

    Args:
        path: the folder.
    """

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    # -- checkpoint state ----------------------------------------------------------------------------------------
    def read_state(self) -> dict[str, Any]:
        """The last checkpoint (``state.json``), or ``{}`` when the run has none yet."""
        path = self.path / STATE_FILE
        return json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}

    def write_state(self, state: dict[str, Any]) -> Path:
        """Replace ``state.json`` atomically."""
        return write_json_atomic(self.path / STATE_FILE, state)

    # -- JSONL records -------------------------------------------------------------------------------------------
    def read_records(self, name: str, model: type[BaseModel], keep: int | None = None) -> list[Any]:
        """The valid records of ``name`` (up to the first unreadable line), the first ``keep`` of them if given."""
        records, _ = read_jsonl(self.path / name, model)
        return records if keep is None else records[:keep]

    def writer(self, name: str, truncate_to: int) -> JsonlWriter:
        """An appending writer on ``name``, cut back to ``truncate_to`` bytes (0: start the file over)."""
        return JsonlWriter(self.path / name, truncate_to=truncate_to)

    # -- memories ------------------------------------------------------------------------------------------------
    def save_memories(self, world_model: Any) -> list[Path]:
        """Save the world model's memories into this folder (none for ``world_model=None``)."""
        return [] if world_model is None else list(world_model.save_memories(self.path))

    def load_memories(self, world_model: Any, folder: str | os.PathLike[str] | None = None) -> None:
        """Replace the world model's memories with those saved in ``folder`` (default: this run folder)."""
        if world_model is not None:
            world_model.load_memories(Path(folder) if folder is not None else self.path)

    def checkpoint(self, world_model: Any, state: dict[str, Any]) -> None:
        """Save the memories, then ``state.json`` (the state names the records the memories have seen)."""
        self.save_memories(world_model)
        self.write_state(state)

    # -- summary -------------------------------------------------------------------------------------------------
    def write_summary(self, summary: BaseModel) -> Path:
        """Write ``summary.json`` atomically from a summary model."""
        return write_json_atomic(self.path / SUMMARY_FILE, summary.model_dump())
