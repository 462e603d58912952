"""The crash injector of the fault tests and ``benchmarks/faults.py`` (library code holds none of it).

:func:`install` adds :func:`crash_hook` to :data:`worldevolver.memory.store.write_hooks`, which sees
every durable write of the process. ``WORLDEVOLVER_CRASH_AT=k`` (read at each write) stops the process
right after its k-th write; ``WORLDEVOLVER_CRASH_MODE`` says how: ``kill`` (the default) sends itself
SIGKILL, ``raise`` raises :class:`SimulatedCrash`, ``torn`` cuts the k-th write in half when it is an
append, then kills. A child process calls :func:`install` before it runs the CLI.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from typing import IO

from worldevolver.memory import store

CRASH_AT_ENV, CRASH_MODE_ENV = "WORLDEVOLVER_CRASH_AT", "WORLDEVOLVER_CRASH_MODE"


class SimulatedCrash(BaseException):
    """The crash of ``raise`` mode (a BaseException: nothing in the run may swallow it)."""


def crash_hook(n: int, label: str, appended: tuple[IO[bytes], bytes] | None) -> None:
    """Crash after write ``n`` if it is the write ``WORLDEVOLVER_CRASH_AT`` names."""
    raw = os.environ.get(CRASH_AT_ENV, "").strip()
    if not raw.isdigit() or int(raw) != n:
        return
    mode = os.environ.get(CRASH_MODE_ENV, "kill")
    if mode == "raise":
        raise SimulatedCrash(f"simulated crash after write {n} ({label})")
    if mode == "torn" and appended is not None:  # keep the first half of the append, as a power cut might
        handle, data = appended
        cut = len(data) - max(1, len(data) // 2)
        os.ftruncate(handle.fileno(), os.fstat(handle.fileno()).st_size - cut)
        os.fsync(handle.fileno())
    os.kill(os.getpid(), signal.SIGKILL)


def install() -> None:
    """Add :func:`crash_hook` to the store's write hooks (once)."""
    if crash_hook not in store.write_hooks:
        store.write_hooks.append(crash_hook)


@contextmanager
def traced_writes() -> Iterator[list[str]]:
    """Collect the label of every durable write made inside the block, in order."""
    trace: list[str] = []

    def hook(n: int, label: str, appended: tuple[IO[bytes], bytes] | None) -> None:
        trace.append(label)

    store.write_hooks.append(hook)
    try:
        yield trace
    finally:
        store.write_hooks.remove(hook)
