"""Fault cases of ``benchmarks/faults.py`` that need more than a kill: misuse, hostile files, stub providers."""

from __future__ import annotations

import errno
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from _faults_lib import CRASH_AT_ENV, CRASH_MODE_ENV, Stub, compare, outputs, run

from worldevolver.evals.datasets.names import resolve_data
from worldevolver.evals.runs.folder import RunDir


def finish(args: list[str], out: Path, log: Path, limit: int = 50) -> tuple[int, str]:
    """Re-run the same command until it completes (a kill may have left nothing to resume from)."""
    for _ in range(limit):
        rc, text = run([*args, "--out", str(out)], log)
        if rc != -9:
            return rc, text
    return -9, "never completed"


def one_line_error(rc: int, text: str, *parts: str) -> bool:
    last = text.strip().splitlines()[-1] if text.strip() else ""
    return (rc == 2 and "Traceback" not in text and last.startswith(("error: ", "stopped: "))
            and all(p in last for p in parts))


def partial(args: list[str], trace: list[str], work: Path, tag: str) -> Path:
    """A run killed inside its fourth trajectory (three checkpoints committed)."""
    states = [i for i, label in enumerate(trace, start=1) if label == "state.json"]
    out = work / "corrupt" / tag
    rc, text = run([*args, "--out", str(out)], work / "logs" / f"partial-{tag}.log",
                   env={CRASH_AT_ENV: str(states[3] + 3), CRASH_MODE_ENV: "kill"})
    assert rc == -9, text
    return out


def flip(path: Path, at: int) -> None:
    data = bytearray(path.read_bytes())
    data[min(at, len(data) - 1)] ^= 0x20
    path.write_bytes(bytes(data))


def generation(out: Path) -> Path:
    return sorted((out / "checkpoint").glob("g*"))[-1]


def misuse(args: list[str], ref_dir: Path, trace: list[str], work: Path, tally: Any) -> None:
    """Two writers, changed options, bad options and data, a full disk, hostile files, a closed pipe."""
    out = partial(args, trace, work, "misuse")
    with RunDir(out).lock():
        rc, text = run([*args, "--out", str(out)], work / "logs" / "two-writers.log")
    tally.add("two writers", 1, int(one_line_error(rc, text, "is in use")), text)
    rc, text = run([*args, "--out", str(out), "--k-episodic", "3"], work / "logs" / "identity.log")
    tally.add("resume with other options", 1, int(one_line_error(rc, text, "other options (k_episodic: 1 -> 3)")), text)
    other = [*args]
    other[other.index("alfworld-small")] = "scienceworld-small"
    rc, text = run([*other, "--out", str(out)], work / "logs" / "identity-data.log")
    tally.add("resume with another data file", 1, int(one_line_error(rc, text, "data_sha256")), text)
    bad = work / "bad"
    bad.mkdir(exist_ok=True)
    (bad / "file").write_text("x")
    (bad / "empty.json").write_text("[]")
    (bad / "malformed.json").write_text('[{"id": 3}, 7]')
    records = bad / "dup.json"
    shipped = json.loads(Path(resolve_data("alfworld-small")).read_text())
    records.write_text(json.dumps(shipped + shipped[:1]))
    (bad / "mem").mkdir(exist_ok=True)
    (bad / "mem" / "episodic.json").write_bytes(b"\xff\xfe")
    cases = {
        "--memory missing": (["--memory", str(bad / "nowhere")], "does not exist"),
        "--memory not UTF-8": (["--memory", str(bad / "mem")], "not UTF-8"),
        "--out is a file": (["--out", str(bad / "file")], "is a file, not a folder"),
        "--cache-dir is a file": (["--cache-mode", "record", "--cache-dir", str(bad / "file")], "--cache-dir"),
        "data file empty": (["--data", str(bad / "empty.json")], "holds no records"),
        "data file all malformed": (["--data", str(bad / "malformed.json")], "is well-formed"),
        "data file duplicate ids": (["--data", str(records)], "is used by records"),
    }
    for name, (extra, message) in cases.items():
        rc, text = run([*args, "--out", str(work / "misuse" / name.replace(" ", "_")), *extra],
                       work / "logs" / "misuse.log")
        tally.add(name, 1, int(one_line_error(rc, text, message)), text)

    def full_disk() -> None:
        real, calls = os.fsync, [0]

        def fsync(fd: int) -> None:
            calls[0] += 1
            if calls[0] > 60:
                raise OSError(errno.ENOSPC, "No space left on device")
            real(fd)

        os.fsync = fsync

    out = work / "misuse" / "full-disk"
    rc, text = run([*args, "--out", str(out)], work / "logs" / "full-disk.log", before=full_disk)
    rc2, _ = finish(args, out, work / "logs" / "full-disk-resume.log")
    ok = one_line_error(rc, text, "No space left on device", "free space, then re-run") and rc2 == 0
    tally.add("full disk (ENOSPC on write)", 1, int(ok and tally.damage(compare(out, outputs(ref_dir)))), text)
    hostile = bad / "semantic.json"
    hostile.write_text('{"format": "worldevolver.semantic", "version": 1, "payload": {"env": "", "k_ms": 1, '
                       '"clock": 1, "rules": [{"key": "x", "text": "\\u001b[2J\\u001b]0;pwned\\u0007 \\u009b31m", '
                       '"created_step": 0, "updated_step": 0}], "pending": [], "n_critic_calls": 1, '
                       '"n_critic_failures": 0}}')
    rc, text = run(["memory", "inspect", str(hostile)], work / "logs" / "inspect.log")
    tally.add("memory inspect: escape sequences", 1, int(rc == 0 and "\x1b" not in text and "\x9b" not in text), text)
    (bad / "list.json").write_text("[1]")
    for name, target in (("memory inspect: not UTF-8", bad / "mem" / "episodic.json"), ("memory inspect: a list",
                         bad / "list.json"), ("report: bad summary", bad)):
        (bad / "summary.json").write_bytes(b"\xff[")
        command = ["report", str(target)] if name.startswith("report") else ["memory", "inspect", str(target)]
        rc, text = run(command, work / "logs" / "bad-files.log")
        tally.add(name, 1, int(one_line_error(rc, text, str(target.name))), text)
    pipe = subprocess.Popen([sys.executable, "-m", "worldevolver.cli", "report", str(ref_dir)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    pipe.stdout.close()
    _, err = pipe.communicate(timeout=300)
    tally.add("stdout closed (| head)", 1, int(pipe.returncode == 0 and b"Traceback" not in err), err.decode())


def providers(work: Path, tally: Any) -> None:
    """Semantic memory and replay-store damage on a stub-backed run, and stubs that reject, hang, fail once."""
    os.environ.setdefault("OPENAI_API_KEY", "sk-stub")
    stub = Stub("ok", work)
    base = ["predict", "--data", "alfworld-small", "--env", "alfworld", "--method", "worldevolver", "--preset", "fast",
            "--model", "openai/stub", "--api-base", stub.url, "--embedder", "none", "--no-progress", "--limit", "60",
            "--cache-mode", "record", "--cache-dir", str(work / "llm")]
    try:
        rc, text = run([*base, "--out", str(work / "stub-ref")], work / "logs" / "stub-ref.log", trace=work / "t.json")
        assert rc == 0, text
        ref, trace = outputs(work / "stub-ref"), json.loads((work / "t.json").read_text())
        assert ref.get("semantic.json", {}).get("payload", {}).get("rules"), "the stub run learnt no rule"
        for name, harm in (("semantic memory changed", lambda o: flip(generation(o) / "semantic.json", 120)),
                           ("semantic memory deleted", lambda o: (generation(o) / "semantic.json").unlink())):
            out = partial(base, trace, work, name.replace(" ", "_"))
            backup = out.with_suffix(".backup")
            shutil.copytree(out, backup)
            harm(out)
            rc, text = run([*base, "--out", str(out)], work / "logs" / "semantic.log")
            refused = one_line_error(rc, text, "semantic.json")
            shutil.rmtree(out)
            shutil.copytree(backup, out)
            rc2, text2 = finish(base, out, work / "logs" / "semantic.resume.log")
            ok = refused and rc2 == 0 and tally.damage(compare(out, ref))
            tally.add(f"corrupt: {name}", 1, int(ok), text + text2)
    finally:
        stub.close()
    replay = base[:base.index("--cache-mode")]
    pwned = b"\x80\x04cos\nsystem\n(S'echo pwned'\ntR."  # os.system("echo pwned") when unpickled
    for i, (name, sql) in enumerate((("replay store: garbage value", "UPDATE Cache SET value = '{not json'"),
                                     ("replay store: pickle row", "UPDATE Cache SET mode = 4, value = ?"),
                                     ("replay store: edited reply (valid JSON)",
                                      """UPDATE Cache SET value = replace(value, '"content": "', '"content": "X')"""),
                                     ("replay store: damaged pages", None))):
        store = work / f"llm-{i}"
        shutil.copytree(work / "llm", store)
        if sql is None:
            flip(store / "cache.db", 4096 + 17)
            with (store / "cache.db").open("r+b") as handle:
                handle.seek(8192)
                handle.write(os.urandom(2048))
        else:
            with sqlite3.connect(store / "cache.db") as db:
                db.execute(sql, (pwned,) if "?" in sql else ())
        rc, text = run([*replay, "--cache-dir", str(store), "--cache-mode", "replay", "--out",
                        str(work / f"replay-{i}")], work / "logs" / f"replay-{i}.log")
        said = {"replay store: pickle row": "pickle mode",
                "replay store: edited reply (valid JSON)": "no longer matches"}
        tally.add(name, 1, int(one_line_error(rc, text, "cache.db", said.get(name, "")) and "pwned" not in text), text)
    zero = ["predict", "--data", "alfworld-small", "--env", "alfworld", "--method", "zero-shot", "--model", "openai/m",
            "--preset", "paper", "--embedder", "none", "--no-progress", "--timeout", "1", "--limit", "3"]
    for mode, expect in (("401", 2), ("hang", 1), ("flaky", 0)):
        stub = Stub(mode, work)
        start = time.perf_counter()
        try:
            rc, text = run([*zero, "--api-base", stub.url, "--max-consecutive-failures", "2", "--cache-dir",
                            str(work / f"llm-{mode}"), "--out", str(work / f"provider-{mode}")],
                           work / "logs" / f"provider-{mode}.log")
            hits, elapsed = stub.hits, time.perf_counter() - start
        finally:
            stub.close()
        ok = rc == expect and "Traceback" not in text and elapsed < 60
        ok = ok and {"401": hits == 1, "hang": "2 consecutive failed predictions" in text, "flaky": hits >= 4}[mode]
        tally.add(f"provider {mode}", 1, int(ok), f"rc={rc} hits={hits} {elapsed:.1f}s {text}")
    ask(work, tally)


def ask(work: Path, tally: Any) -> None:
    """``ask --timeout 1`` against stubs that hang, reject (401) or speak another protocol: one line naming the
    endpoint, exit 2, in well under a minute."""
    for mode in ("hang", "401", "html"):
        stub = Stub(mode, work)
        start = time.perf_counter()
        try:
            rc, text = run(["ask", "--model", "openai/m", "--api-base", stub.url, "--timeout", "1", "hi"],
                           work / "logs" / f"ask-{mode}.log")
        finally:
            stub.close()
        elapsed = time.perf_counter() - start
        ok = one_line_error(rc, text, stub.url) and elapsed < 60
        tally.add(f"ask: provider {mode}", 1, int(ok), f"rc={rc} {elapsed:.1f}s {text}")
