"""Readable, atomic JSON persistence shared by every memory.

Each file is an indented JSON object ``{"format": ..., "version": ..., "payload": ...}``
so that a person can audit its rules and transitions. Writes go to a temporary file in
the same directory followed by :func:`os.replace`, so a crash never leaves a half-written
file behind. Loading a missing, corrupt, foreign or newer-version file raises
:class:`MemoryFileError` naming the file.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

FORMAT_VERSION = 1


class MemoryFileError(ValueError):
    """A memory file could not be read as the expected format."""


class MemoryFile(BaseModel):
    """Envelope written around every persisted memory."""

    format: str
    version: int = FORMAT_VERSION
    payload: dict[str, Any]


def save_json(path: str | os.PathLike[str], fmt: str, payload: dict[str, Any]) -> Path:
    """Atomically write ``payload`` under the envelope ``fmt`` as indented JSON.

    Args:
        path: Destination file; its parent directory is created if missing.
        fmt: Format name, checked again on load (e.g. ``"worldevolver.episodic"``).
        payload: JSON-serialisable content.

    Returns:
        The destination path.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    text = MemoryFile(format=fmt, payload=payload).model_dump_json(indent=2)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return dest


def load_json(path: str | os.PathLike[str], fmt: str) -> dict[str, Any]:
    """Read a file written by :func:`save_json` and return its payload.

    Raises:
        MemoryFileError: The file is missing, not JSON, has the wrong format name or an
            unsupported version. The message names the file.
    """
    src = Path(path)
    try:
        raw = src.read_text(encoding="utf-8")
    except OSError as exc:
        raise MemoryFileError(f"cannot read memory file {src}: {exc}") from exc
    try:
        envelope = MemoryFile.model_validate(json.loads(raw))
    except (json.JSONDecodeError, ValidationError) as exc:
        raise MemoryFileError(f"{src} is not a worldevolver memory file: {exc}") from exc
    if envelope.format != fmt:
        raise MemoryFileError(f"{src} holds format {envelope.format!r}, expected {fmt!r}")
    if envelope.version > FORMAT_VERSION:
        raise MemoryFileError(
            f"{src} has format version {envelope.version}; this code reads <= {FORMAT_VERSION}"
        )
    return envelope.payload


def validate_payload(model: type[BaseModel], payload: dict[str, Any], path: str | os.PathLike[str]) -> Any:
    """Validate ``payload`` against ``model``, re-raising errors as :class:`MemoryFileError`."""
    try:
        return model.model_validate(payload)
    except ValidationError as exc:
        raise MemoryFileError(f"{path} has invalid content: {exc}") from exc
