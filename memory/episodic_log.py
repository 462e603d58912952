"""The episodic memory's append-only log: checkpoints that cost what was added, not the whole memory.

A run checkpoint saves the episodic memory as a small header (``episodic.json`` in the checkpoint's
generation folder) naming a *segment* of one JSONL log shared by every generation: bytes
``[start, end)``, the number of transitions and their SHA-256. Saving appends only the transitions
added since the last save; a cleared memory (the reset control) starts a new segment at the end of
the log. Bytes of a segment a saved header names are never rewritten: only a tail that no save of
this memory has named yet (what a crash appended before its header was committed) is cut before
the next append. Loading reads the segment, checks its length, hash and count, and refuses any
mismatch with a :class:`~worldevolver.memory.store.MemoryFileError` naming the log and the header.

The memory keeps a :class:`LogCursor` (which list it wrote from, how much, where, the running
hash), so the next save appends where the last one ended; a cleared memory has a new record list,
which the cursor detects by identity.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

from worldevolver.memory.store import MemoryFileError, append_durable, validate_payload


class LogSegment(BaseModel):
    """A checkpoint header's payload: the memory is bytes ``[start, end)`` of the JSONL ``log``."""

    log: str = Field(description="the JSONL log, relative to the header's folder")
    start: int = Field(ge=0)
    end: int = Field(ge=0)
    count: int = Field(ge=0)
    sha256: str


@dataclass(slots=True)
class LogCursor:
    """What a memory has written to its log: the list it wrote from, how many, where, and the running hash."""

    path: Path
    records: list[Any]
    n: int
    start: int
    end: int
    hasher: Any


def is_segment_header(payload: dict[str, Any]) -> bool:
    """Whether a memory file's payload is a log header (else it holds the transitions inline)."""
    return "log" in payload


def append_records(cursor: LogCursor | None, records: list[Any], log: Path, encode: Callable[[Any], str]) -> LogCursor:
    """Append the records not yet in ``log`` (one JSON line each, fsynced) and return the updated cursor."""
    log = Path(os.path.normpath(log.absolute()))
    same_log = cursor is not None and cursor.path == log
    if cursor is None or not same_log or cursor.records is not records or cursor.n > len(records):
        base = cursor.end if same_log and cursor is not None else (log.stat().st_size if log.exists() else 0)
        cursor = LogCursor(log, records, 0, base, base, hashlib.sha256())
    data = b"".join(encode(r).encode("utf-8") + b"\n" for r in records[cursor.n:])
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("ab") as handle:
        handle.truncate(cursor.end)  # a tail no saved header names: a crash appended it, nothing reads it
        handle.seek(cursor.end)
        if data:
            append_durable(handle, data, log.name)
    cursor.n, cursor.end = len(records), cursor.end + len(data)
    cursor.hasher.update(data)
    return cursor


def segment_header(cursor: LogCursor, header: Path) -> dict[str, Any]:
    """The payload of the header file ``header`` for the segment ``cursor`` ends."""
    relative = os.path.relpath(cursor.path, header.absolute().parent)
    return LogSegment(log=relative, start=cursor.start, end=cursor.end, count=cursor.n,
                      sha256=cursor.hasher.hexdigest()).model_dump()


def read_segment(payload: dict[str, Any], header: Path) -> tuple[list[bytes], Callable[[list[Any]], LogCursor]]:
    """The lines of the segment a header names (checked), and a function making the cursor for the loaded list.

    Raises:
        MemoryFileError: the log is missing, shorter than the header says, or changed.
    """
    segment = validate_payload(LogSegment, payload, header)
    log = Path(os.path.normpath(header.absolute().parent / segment.log))
    try:
        with log.open("rb") as handle:
            handle.seek(segment.start)
            raw = handle.read(max(0, segment.end - segment.start))
    except OSError as exc:
        raise MemoryFileError(f"cannot read the episodic log {log} that {header} names: {exc.strerror}") from exc
    if len(raw) != segment.end - segment.start:
        raise MemoryFileError(f"{log} is shorter than {header} says ({segment.start + len(raw)} < {segment.end} "
                              "bytes): the log was truncated")
    if hashlib.sha256(raw).hexdigest() != segment.sha256:
        raise MemoryFileError(f"{log} does not match {header} (the SHA-256 of bytes {segment.start}-{segment.end} "
                              "differs): the log was changed")
    lines = raw.splitlines()
    if len(lines) != segment.count:
        raise MemoryFileError(f"{log} holds {len(lines)} transition(s) in the segment {header} names, "
                              f"which says {segment.count}")

    def cursor(records: list[Any]) -> LogCursor:
        return LogCursor(log, records, segment.count, segment.start, segment.end, hashlib.sha256(raw))

    return lines, cursor
