"""Readable, atomic JSON persistence shared by every memory.

Each file is an indented JSON object ``{"format": ..., "version": ..., "payload": ...}``
so that a person can audit its rules and transitions. Writes go to a temporary file in
the same directory followed by :func:`os.replace`, so a crash never leaves a half-written
file behind. Loading a missing, corrupt, foreign or newer-version file raises
:class:`MemoryFileError` naming the file.

:func:`write_atomic` and :func:`write_json_atomic` are the one atomic writer of the package:
memories and run folders (state, summaries, tau files) all write through them.
"""

from __future__ import annotations

import functools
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


@functools.cache
def _umask() -> int:
    """The process umask (read once: ``os.umask`` can only be read by setting it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically and durably.

    The text goes to a unique temporary file in the destination's folder (created if missing),
    is flushed and fsynced, then renamed over ``path``; on any failure the temporary file is
    removed and ``path`` keeps its previous content. The file gets the permissions of a file
    created with :func:`open` (``0o666`` less the umask), not ``mkstemp``'s private ``0o600``.

    Returns:
        The destination path.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    try:
        if hasattr(os, "fchmod"):  # POSIX
            os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return dest


def write_json_atomic(path: str | os.PathLike[str], payload: Any) -> Path:
    """Write ``payload`` as indented JSON (non-ASCII kept, unknown types as ``str``) with :func:`write_atomic`."""
    return write_atomic(path, json.dumps(payload, indent=2, ensure_ascii=False, default=str) + "\n")


def save_json(path: str | os.PathLike[str], fmt: str, payload: dict[str, Any]) -> Path:
    """Atomically write ``payload`` under the envelope ``fmt`` as indented JSON.

    Args:
        path: Destination file; its parent directory is created if missing.
        fmt: Format name, checked again on load (e.g. ``"worldevolver.episodic"``).
        payload: JSON-serialisable content.

    Returns:
        The destination path.
    """
    return write_atomic(path, MemoryFile(format=fmt, payload=payload).model_dump_json(indent=2) + "\n")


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
