"""Readable, atomic JSON persistence shared by every memory.

Each file is an indented JSON object ``{"format": ..., "version": ..., "payload": ...}``
so that a person can audit its rules and transitions. Writes go to a temporary file in
the same directory followed by :func:`os.replace`, so a crash never leaves a half-written
file behind. Loading a missing, corrupt, foreign or newer-version file raises
:class:`MemoryFileError` naming the file.

:func:`write_atomic` and :func:`write_json_atomic` are the one atomic writer of the package:
memories and run folders (state, summaries, tau files) all write through them;
:func:`append_durable` is the one appending writer (JSONL records, the episodic log).

Every durable write ends in :func:`write_point`, which numbers the writes of the process and calls
each of :data:`write_hooks` (empty in a run). The fault tests install their crash injector there
(``tests/crash_injector.py``), so a crash can be placed between any two writes of a checkpoint.
"""

from __future__ import annotations

import functools
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from pydantic import BaseModel, ValidationError

FORMAT_VERSION = 1
WriteHook = Callable[[int, str, "tuple[IO[bytes], bytes] | None"], None]
write_hooks: list[WriteHook] = []
"""Called after every durable write with its number in this process, its label (the file's name) and, for an
append, the open file and the bytes appended. No library code adds one; fault injection and write traces do."""
_writes = [0]  # durable writes made by this process (see write_point)


class MemoryFileError(ValueError):
    """A memory file could not be read as the expected format."""


class MemoryFile(BaseModel):
    """Envelope written around every persisted memory."""

    format: str
    version: int = FORMAT_VERSION
    payload: dict[str, Any]


def write_count() -> int:
    """Durable writes made so far by this process."""
    return _writes[0]


def reset_write_count() -> None:
    """Start counting writes from zero again (in-process fault tests)."""
    _writes[0] = 0


def write_point(label: str, appended: tuple[IO[bytes], bytes] | None = None) -> None:
    """Count one durable write and call :data:`write_hooks` with it."""
    _writes[0] += 1
    for hook in list(write_hooks):
        hook(_writes[0], label, appended)


def append_durable(handle: IO[bytes], data: bytes, label: str) -> None:
    """Append ``data`` to an open binary file, flush and fsync it, then count the write (:func:`write_point`)."""
    try:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    except OSError as exc:  # a full disk, a vanished device: name the file
        named = _named(exc, getattr(handle, "name", None))
        if named is exc:
            raise
        raise named from exc
    write_point(label, (handle, data))


def _named(exc: OSError, filename: object) -> OSError:
    """``exc`` with the file it was about, when it names none (``fsync`` and ``write`` errors do not)."""
    if exc.filename is not None or filename is None or exc.errno is None:
        return exc
    return type(exc)(exc.errno, exc.strerror, str(filename))


def fsync_dir(path: str | os.PathLike[str]) -> None:
    """fsync a folder, so the renames and new files in it survive a power cut (no-op where unsupported)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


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
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        named = _named(exc, dest)
        if named is exc:
            raise
        raise named from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    write_point(dest.name)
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
    envelope = read_envelope(src)
    if envelope.format != fmt:
        raise MemoryFileError(f"{src} holds format {envelope.format!r}, expected {fmt!r}")
    if envelope.version > FORMAT_VERSION:
        raise MemoryFileError(
            f"{src} has format version {envelope.version}; this code reads <= {FORMAT_VERSION}"
        )
    return envelope.payload


def read_envelope(path: str | os.PathLike[str]) -> MemoryFile:
    """The envelope of a memory file, whatever its format.

    Raises:
        MemoryFileError: the file is missing, unreadable, not UTF-8, not JSON or not an envelope (named).
    """
    src = Path(path)
    try:
        raw = src.read_text(encoding="utf-8")
    except OSError as exc:
        raise MemoryFileError(f"cannot read memory file {src}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise MemoryFileError(f"{src} is not UTF-8 text (byte {exc.start}): not a worldevolver memory file") from exc
    try:
        return MemoryFile.model_validate(json.loads(raw))
    except (json.JSONDecodeError, ValidationError) as exc:
        reason = str(exc) if isinstance(exc, json.JSONDecodeError) else _first_error(exc)
        raise MemoryFileError(f"{src} is not a worldevolver memory file ({reason})") from exc


def validate_payload(model: type[BaseModel], payload: dict[str, Any], path: str | os.PathLike[str]) -> Any:
    """Validate ``payload`` against ``model``, re-raising errors as :class:`MemoryFileError`."""
    try:
        return model.model_validate(payload)
    except ValidationError as exc:
        raise MemoryFileError(f"{path} has invalid content ({_first_error(exc)})") from exc


def _first_error(exc: ValidationError) -> str:
    """A pydantic error in one line: the count, and where and what the first one is."""
    first = exc.errors()[0]
    where = ".".join(str(part) for part in first["loc"]) or "top level"
    return f"{exc.error_count()} error(s); first at {where}: {first['msg']}"
