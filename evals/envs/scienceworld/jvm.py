"""Fresh ScienceWorld simulators: one JVM per episode, the next one started in the background.

ScienceWorld's worlds depend on everything its JVM did before: object ids and identity hashes
carry over from one ``load`` to the next, and they order the objects in observations and steer
the gold-path generator. Measured on ``boil`` variation 24 (test split): loading it twice in one
JVM gave two gold paths and two trajectories; after ``melt`` it gave a 120-action path, in a fresh
JVM 126. Generating the gold path also changes the world: 4 of the first 31 test-set gold paths
that win in their own world lose when played in the same task loaded without generating one.

So every episode runs in a JVM that has loaded its task, with its gold path, and nothing before.
Its world is then a function of (task, variation, simplifications, actions), up to JVM thread
timing: compiler threads started on demand shift the identity-hash seeds (1 of 8 fresh processes
got another world); :data:`JVM_OPTIONS` starts them all at start-up (12 of 12 identical; see
``docs/results.md``). The collector matters too: under ``-XX:+UseSerialGC`` boil:22 is another
world, in which its own gold path loses, so the default collector is kept. Some heating, growing
and genetics tasks still vary between episodes; that residue is the simulator's own.
"""

from __future__ import annotations

import contextlib
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

# Compiler threads all made at start-up; a 1 GB heap (boil:22's gold path and episode peak at 0.8 GB
# resident against 2.9 GB without a cap, same world), since a run holds up to four JVMs per worker.
JVM_OPTIONS = ("-XX:-UseDynamicNumberOfCompilerThreads", "-Xmx1g")
_LAUNCH_LOCK = threading.Lock()  # JAVA_TOOL_OPTIONS is process-wide while a JVM is spawned


def launch_simulator(step_limit: int) -> Any:
    """A new ``scienceworld.ScienceWorldEnv`` (its own JVM) started with :data:`JVM_OPTIONS`."""
    from scienceworld import ScienceWorldEnv

    with _LAUNCH_LOCK:
        before = os.environ.get("JAVA_TOOL_OPTIONS")
        os.environ["JAVA_TOOL_OPTIONS"] = " ".join(filter(None, [before, *JVM_OPTIONS]))
        try:
            return ScienceWorldEnv("", envStepLimit=step_limit)
        finally:
            if before is None:
                del os.environ["JAVA_TOOL_OPTIONS"]
            else:
                os.environ["JAVA_TOOL_OPTIONS"] = before


def close_simulator(sim: Any) -> None:
    """Shut a simulator's JVM down; a dead gateway does not raise."""
    with contextlib.suppress(Exception):
        sim.close()


Key = tuple[str, int, str]  # (task name, variation, simplifications)


class EpisodeSimulators:
    """JVMs that have loaded one task and nothing before, the next one prepared in the background.

    Each JVM is handed out once. Runs reset the same task several times in a row (trials), so
    the next JVM loads the task just handed out while the episode runs; another task waits for
    a JVM to start and load (about 1 s plus the gold-path generation).

    Args:
        step_limit: the simulators' episode step limit.
    """

    def __init__(self, step_limit: int) -> None:
        self.step_limit = step_limit
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="scienceworld-jvm")
        self._next: tuple[Key, Future[Any]] | None = None
        self._closed = False

    def _prepare(self, key: Key) -> Any:
        """A new JVM that has loaded ``key`` (run on the pool's thread, so every load runs alike)."""
        sim = launch_simulator(self.step_limit)
        try:
            sim.load(*key, generateGoldPath=True)
        except Exception:
            close_simulator(sim)
            raise
        return sim

    def load(self, key: Key) -> Any:
        """A JVM that has loaded ``key`` with its gold path and nothing else; the next one starts now."""
        if self._closed:
            raise RuntimeError("EpisodeSimulators is closed")
        following, self._next = self._next, None
        try:
            if following is not None:
                prepared, future = following
                if prepared == key and future.exception() is None:
                    return future.result()
                with contextlib.suppress(Exception):
                    close_simulator(future.result())
            return self._pool.submit(self._prepare, key).result()
        finally:  # the spare is spent either way
            self._next = (key, self._pool.submit(self._prepare, key))

    def close(self) -> None:
        """Shut the prepared JVM down (idempotent)."""
        self._closed = True
        following, self._next = self._next, None
        if following is not None:
            with contextlib.suppress(Exception):
                close_simulator(following[1].result())
        self._pool.shutdown(wait=True)
