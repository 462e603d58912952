"""Helpers of ``benchmarks/faults.py``: forked CLI runs, run comparison, a loopback OpenAI-compatible stub.

Runs are forked from a parent that has already imported the package, DSPy and litellm, so a child
starts working at once and a random ``kill -9`` lands inside the run, not in the imports. A child
is the real console script (:func:`worldevolver.cli.main`) with its stdout and stderr in files.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import crash_injector  # noqa: E402  (the fault tests' crash injector: library code holds none)

CRASH_AT_ENV, CRASH_MODE_ENV = crash_injector.CRASH_AT_ENV, crash_injector.CRASH_MODE_ENV
TIMING = ("latency", "seconds", "_ms", "wall", "per_s")
KEYS = {"transitions.jsonl": ("trajectory_id", "step"), "steps.jsonl": ("task_id", "trial", "step"),
        "trials.jsonl": ("task_id", "trial")}
SNAPSHOTS = ("episodic.json", "semantic.json")


def warm_up() -> None:
    """Import what every run needs, so forked children start at once."""
    import dspy  # noqa: F401
    import litellm  # noqa: F401

    import worldevolver.cli  # noqa: F401
    from worldevolver.evals.envs.registry import get_spec
    from worldevolver.lm.factory import make_lm

    for env in ("alfworld", "scienceworld"):
        get_spec(env)
    make_lm("local/gemma-3-270m")


class Child:
    """One forked ``worldevolver`` run."""

    def __init__(self, args: list[str], log: Path, env: dict[str, str] | None = None,
                 before: Callable[[], None] | None = None, trace: Path | None = None):
        log.parent.mkdir(parents=True, exist_ok=True)
        sys.stdout.flush()
        sys.stderr.flush()
        self.log, self.started = log, time.perf_counter()
        self.pid = os.fork()
        if self.pid == 0:  # the child: never returns
            code = 3
            try:
                fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
                os.dup2(fd, 1)
                os.dup2(fd, 2)
                os.environ.update(env or {})
                from worldevolver.cli import main
                from worldevolver.memory import store

                store.reset_write_count()
                crash_injector.install()
                if before:
                    before()
                with crash_injector.traced_writes() as labels:
                    code = main(args)
                if trace:
                    trace.write_text(json.dumps(labels))
            except BaseException:  # noqa: BLE001 - report anything, exit anyway
                import traceback

                traceback.print_exc()
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
        self.rc: int | None = None

    def poll(self) -> int | None:
        if self.rc is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.rc = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        return self.rc

    def wait(self, timeout: float = 600.0) -> int:
        deadline = time.perf_counter() + timeout
        while self.poll() is None:
            if time.perf_counter() > deadline:
                self.kill()
                break
            time.sleep(0.002)
        return self.rc if self.rc is not None else -9

    def kill(self) -> bool:
        """SIGKILL the child if it still runs; True when the signal hit a running process."""
        if self.poll() is not None:
            return False
        os.kill(self.pid, signal.SIGKILL)
        os.waitpid(self.pid, 0)
        self.rc = -9
        return True

    @property
    def output(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


def run(args: list[str], log: Path, **kw: Any) -> tuple[int, str]:
    child = Child(args, log, **kw)
    rc = child.wait()
    return rc, child.output


def canonical(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: canonical(v) for k, v in value.items() if not any(t in k for t in TIMING)}
    if isinstance(value, list):
        return [canonical(v) for v in value]
    return value


def outputs(out: Path) -> dict[str, Any]:
    """The records (timing removed) and final memory snapshots of a run folder."""
    found: dict[str, Any] = {}
    for name in KEYS:
        if (out / name).exists():
            found[name] = [canonical(json.loads(line)) for line in (out / name).read_text().splitlines()]
    for name in SNAPSHOTS:
        if (out / name).exists():
            found[name] = json.loads((out / name).read_text())
    return found


def compare(out: Path, reference: dict[str, Any]) -> tuple[int, int, int]:
    """(lost, duplicated, leaked) of a finished run against the clean run's outputs.

    lost: reference records missing; duplicated: records present more than once (or not in the
    reference); leaked: records whose content differs (a prediction made with memory ahead of the
    records) plus final memories that differ.
    """
    found = outputs(out)
    lost = duplicated = leaked = 0
    for name, fields in KEYS.items():
        if name not in reference:
            continue
        ref = {tuple(r[f] for f in fields): r for r in reference[name]}
        got = found.get(name, [])
        counts = Counter(tuple(r[f] for f in fields) for r in got)
        lost += sum(1 for key in ref if key not in counts)
        duplicated += sum(n - 1 for n in counts.values()) + sum(1 for key in counts if key not in ref)
        seen = {tuple(r[f] for f in fields): r for r in got}
        leaked += sum(1 for key, r in seen.items() if key in ref and r != ref[key])
    leaked += sum(1 for name in SNAPSHOTS if name in reference and found.get(name) != reference[name])
    return lost, duplicated, leaked


# -- a loopback OpenAI-compatible stub, run as its own process (no thread in the forking parent) ---------------
STUB_CODE = r'''
import http.server, json, sys, time
mode, hits_file = sys.argv[1], sys.argv[2]
hits = [0]
class H(http.server.BaseHTTPRequestHandler):
    def do_POST(self):
        body = self.rfile.read(int(self.headers.get("content-length") or 0))
        hits[0] += 1
        open(hits_file + ".body", "wb").write(body)
        open(hits_file, "w").write(str(hits[0]))
        if mode == "hang":
            time.sleep(3600)
        status = {"401": 401, "flaky": 500 if hits[0] == 1 else 200}.get(mode, 200)
        if mode == "html":  # another protocol: a web page, not an OpenAI reply
            data = b"<html><body>it works</body></html>"
            self.send_response(200)
            self.send_header("content-type", "text/html")
            self.send_header("content-length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
            return
        body = {"id": "x", "object": "chat.completion", "created": 0, "model": "m",
                "choices": [{"index": 0, "finish_reason": "stop",
                             "message": {"role": "assistant", "content": "You see nothing."}}],
                "usage": {"prompt_tokens": 1, "completion_tokens": 3, "total_tokens": 4}}
        if status != 200:
            body = {"error": {"message": f"stub status {status}", "type": "stub"}}
        data = json.dumps(body).encode()
        self.send_response(status)
        self.send_header("content-type", "application/json")
        self.send_header("content-length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)
    def log_message(self, *a):
        pass
server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), H)
print(server.server_address[1], flush=True)
server.serve_forever()
'''


class Stub:
    """``mode``: ok (200), 401, hang (accepts, never answers) or flaky (500 once, then 200)."""

    def __init__(self, mode: str, work: Path):
        self.hits_file = work / f"stub-{mode}-{time.monotonic_ns()}.hits"
        self.proc = subprocess.Popen([sys.executable, "-c", STUB_CODE, mode, str(self.hits_file)],
                                     stdout=subprocess.PIPE, text=True)
        self.url = f"http://127.0.0.1:{int(self.proc.stdout.readline())}/v1"

    @property
    def hits(self) -> int:
        return int(self.hits_file.read_text() or 0) if self.hits_file.exists() else 0

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait()
