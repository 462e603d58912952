"""Randomized fault-injection campaign: kill -9 at random moments and at exact writes, every corruption class.

Over real CLI runs (forked from a warm parent: the console script, not a mock): a long retrieval-copy
``predict`` on each shipped set (``alfworld-small`` 217 + ``scienceworld-small`` 394 = 611 transitions)
and an expert ``plan`` on ALFWorld with a retrieval-copy world model are killed with SIGKILL at random
moments until at least ``--kills`` kills have landed, and at random exact writes
(``WORLDEVOLVER_CRASH_AT``: after the k-th write, or with the k-th append torn in half); each is resumed
with the same command until it completes and compared with a clean run: ``lost`` records missing,
``duplicated`` records present twice, ``leaked`` records (or final memories) that differ from the clean
run (what memory ahead of its records produces). Then every corruption class is applied to a partly done
run (state.json, records, checkpoint memories and log, the replay store), plus two writers, changed
options, bad options and data, a full disk, hostile memory files, a closed pipe, loopback providers that
reject (401), hang or fail once (500) (and ``ask`` against them, and one speaking another protocol), and
files that look valid but must not be trusted (``_faults_trust.py``: hostile program files, reordered
Word2World system messages, bad embedding-cache rows), and the readers of finished runs
(``_faults_readers.py``: a raised ``trajectories_done``, a ``.lock`` folder, edited grid chains before
``table2``, ``merge`` and ``export``, partial exports, formula cells in CSV, data forging prompt
markers, ``kill -9`` of a ``table2 --workers 2`` driver). A class is *handled* when the run either stops
with a one-line error naming the file (exit 2; then, the damage undone, it resumes to the clean result)
or recovers to the clean result by itself, as specified.

Usage: python benchmarks/faults.py [--kills 50] [--points 24] [--seed 0] [--work DIR] [--only all|trust|readers]
The last line reads ``faults_injected=… handled=… lost=… duplicated=… leaked=… mishandled=…``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import table  # noqa: E402
from _faults_cases import finish, flip, generation, misuse, one_line_error, partial, providers  # noqa: E402
from _faults_lib import CRASH_AT_ENV, CRASH_MODE_ENV, Child, compare, outputs, run, warm_up  # noqa: E402
from _faults_readers import readers  # noqa: E402
from _faults_trust import trust  # noqa: E402

COMMON = ["--method", "retrieval-copy", "--embedder", "none", "--no-progress"]
RUNS = {
    "predict-alfworld": ["predict", "--data", "alfworld-small", "--env", "alfworld", *COMMON],
    "predict-scienceworld": ["predict", "--data", "scienceworld-small", "--env", "scienceworld", *COMMON],
    "plan-alfworld": ["plan", "--env", "alfworld", "--agent", "expert", "--expert-p", "0.2", "--world-model",
                      "retrieval-copy", "--tasks", "3", "--trials", "2", "--max-steps", "12", "--no-progress"],
}


class Tally:
    def __init__(self) -> None:
        self.rows: dict[str, list[int]] = {}
        self.lost = self.duplicated = self.leaked = 0
        self.unhandled: list[str] = []
        self.positions: dict[str, list[int]] = {}  # records on disk when each random kill landed

    def add(self, name: str, injected: int, handled: int, note: str = "") -> None:
        row = self.rows.setdefault(name, [0, 0])
        row[0] += injected
        row[1] += handled
        if handled < injected:
            self.unhandled.append(f"{name}: {note[-400:]}")
        print(f"  {name}: {handled}/{injected} handled", flush=True)

    def damage(self, counts: tuple[int, int, int]) -> bool:
        self.lost, self.duplicated, self.leaked = (a + b for a, b in zip((self.lost, self.duplicated, self.leaked),
                                                                         counts, strict=True))
        return counts == (0, 0, 0)


def random_kills(name: str, ref: dict, seconds: float, target: int, rng: random.Random, work: Path,
                 tally: Tally) -> None:
    args, delivered, rounds = RUNS[name], 0, 0
    while delivered < target:
        out, kills = work / "kill" / f"{name}-{rounds}", 0
        for _ in range(400):
            child = Child([*args, "--out", str(out)], work / "logs" / f"{name}-{rounds}.log")
            deadline = time.perf_counter() + rng.uniform(0.0, seconds)
            while child.poll() is None and time.perf_counter() < deadline:
                time.sleep(0.0005)
            if not child.kill():
                break
            kills += 1
            records = out / ("steps.jsonl" if name.startswith("plan") else "transitions.jsonl")
            tally.positions.setdefault(name, []).append(records.read_bytes().count(b"\n") if records.exists() else 0)
        ok = child.rc == 0 and tally.damage(compare(out, ref))
        tally.add(f"kill -9 at a random moment ({name})", kills, kills if ok else 0, child.output)
        delivered, rounds = delivered + kills, rounds + 1


def point_kills(name: str, ref: dict, trace: list[str], n: int, rng: random.Random, work: Path, tally: Tally) -> None:
    args = RUNS[name]
    checkpoint_writes = [i for i, label in enumerate(trace, start=1) if not label.endswith(("s.jsonl", "steps.jsonl"))]
    for i in range(n):
        k = rng.choice(checkpoint_writes) if i % 2 else rng.randint(1, len(trace))
        mode = rng.choice(("kill", "torn"))
        out, log = work / "point" / f"{name}-{i}", work / "logs" / f"point-{name}-{i}.log"
        hit, _ = run([*args, "--out", str(out)], log, env={CRASH_AT_ENV: str(k), CRASH_MODE_ENV: mode})
        rc, text = finish(args, out, log)
        ok = hit == -9 and rc == 0 and tally.damage(compare(out, ref))
        tally.add(f"crash after an exact write ({mode})", 1, int(ok), f"k={k} ({trace[k - 1]}) rc={hit},{rc} {text}")


def corruptions(ref: dict, trace: list[str], work: Path, tally: Tally) -> None:
    args = RUNS["predict-alfworld"]
    damage = {
        "state.json garbage": (lambda o: (o / "state.json").write_text("{garbage"), "state.json is not JSON"),
        "state.json empty": (lambda o: (o / "state.json").write_text(""), "state.json is empty"),
        "state.json a list": (lambda o: (o / "state.json").write_text("[]"), "holds a JSON list"),
        "state.json deleted": (lambda o: (o / "state.json").unlink(), "but no state.json"),
        "state.json older format": (lambda o: (o / "state.json").write_text('{"n_records": 9, "bytes": 99}'),
                                    "older worldevolver"),
        "transitions.jsonl truncated": (lambda o: os.truncate(o / "transitions.jsonl", 2000), "is shorter than"),
        "transitions.jsonl middle changed": (lambda o: flip(o / "transitions.jsonl", 1500), "does not match"),
        "memory header changed": (lambda o: flip(generation(o) / "episodic.json", 90), "episodic.json does not"),
        "memory header deleted": (lambda o: (generation(o) / "episodic.json").unlink(), "episodic.json is gone"),
        "memory header not UTF-8": (lambda o: (generation(o) / "episodic.json").write_bytes(b"\xff\xfe\x00"),
                                    "episodic.json does not"),
        "generation folder deleted": (lambda o: shutil.rmtree(generation(o)), "is gone"),
        "episodic log middle changed": (lambda o: flip(o / "checkpoint" / "episodic.jsonl", 2500), "does not match"),
        "episodic log truncated": (lambda o: os.truncate(o / "checkpoint" / "episodic.jsonl", 100), "is shorter"),
    }
    recover = {
        "transitions.jsonl garbage tail": lambda o: (o / "transitions.jsonl").open("ab").write(b'{"index": 7, "tr'),
        "episodic log garbage tail": lambda o: (o / "checkpoint" / "episodic.jsonl").open("ab").write(b"\0\0junk\n"),
        "stale temp file and orphan generation": lambda o: ((o / ".state.json.x.tmp").write_text("{"),
                                                            (o / "checkpoint" / "g999999").mkdir()),
    }
    for i, (name, (harm, message)) in enumerate(damage.items()):
        out = partial(args, trace, work, f"d{i}")
        backup = work / "corrupt" / f"d{i}.backup"
        shutil.copytree(out, backup)
        harm(out)
        log = work / "logs" / f"corrupt-{i}.log"
        rc, text = run([*args, "--out", str(out)], log)
        refused = one_line_error(rc, text, message)
        shutil.rmtree(out)
        shutil.copytree(backup, out)  # the damage undone: the refused resume must have changed nothing
        rc2, text2 = finish(args, out, log.with_suffix(".resume.log"))
        tally.add(f"corrupt: {name}", 1, int(refused and rc2 == 0 and tally.damage(compare(out, ref))), text + text2)
    for i, (name, harm) in enumerate(recover.items()):
        out = partial(args, trace, work, f"r{i}")
        harm(out)
        rc, text = finish(args, out, work / "logs" / f"recover-{i}.log")
        tally.add(f"corrupt: {name} (recovers)", 1, int(rc == 0 and tally.damage(compare(out, ref))), text)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=50, help="random kill -9 over the predict runs (at least)")
    parser.add_argument("--plan-kills", type=int, default=12, help="random kill -9 over the planning run")
    parser.add_argument("--points", type=int, default=24, help="crashes at random exact writes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", default=None, help="working folder (default: a temporary one, removed)")
    parser.add_argument("--only", choices=("all", "trust", "readers"), default="all",
                        help="trust: only the classes of files that look valid (_faults_trust.py); readers: only "
                             "those of _faults_readers.py (checkpoint edits, grid and export readers, a killed driver)")
    opts = parser.parse_args()
    rng = random.Random(opts.seed)
    work = Path(opts.work or tempfile.mkdtemp(prefix="faults-")).absolute()
    work.mkdir(parents=True, exist_ok=True)
    os.chdir(work)
    warm_up()
    tally, refs = Tally(), {}
    start = time.perf_counter()
    wanted = {"all": list(RUNS), "trust": [], "readers": ["predict-alfworld"]}[opts.only]
    for name, args in ((n, RUNS[n]) for n in wanted):
        t0 = time.perf_counter()
        rc, text = run([*args, "--out", str(work / "ref" / name)], work / "logs" / f"ref-{name}.log",
                       trace=work / f"trace-{name}.json")
        assert rc == 0, text
        refs[name] = (outputs(work / "ref" / name), time.perf_counter() - t0,
                      json.loads((work / f"trace-{name}.json").read_text()))
        print(f"clean {name}: {refs[name][1]:.1f}s, {len(refs[name][2])} writes", flush=True)
    share = {"predict-alfworld": opts.kills // 2, "predict-scienceworld": opts.kills - opts.kills // 2,
             "plan-alfworld": opts.plan_kills}
    for name, (ref, seconds, trace) in (refs.items() if opts.only == "all" else ()):
        random_kills(name, ref, seconds, share[name], rng, work, tally)
        point_kills(name, ref, trace, opts.points // 3, rng, work, tally)
    if opts.only == "all":
        ref, _, trace = refs["predict-alfworld"]
        corruptions(ref, trace, work, tally)
        misuse(RUNS["predict-alfworld"], work / "ref" / "predict-alfworld", trace, work, tally)
        providers(work, tally)
    if opts.only in ("all", "trust"):
        trust(RUNS["predict-alfworld"], work, tally)
    if opts.only in ("all", "readers"):
        ref, _, trace = refs["predict-alfworld"]
        readers(RUNS["predict-alfworld"], ref, trace, work, tally)
    injected = sum(r[0] for r in tally.rows.values())
    handled = sum(r[1] for r in tally.rows.values())
    print(table(["fault class", "injected", "handled"], [[k, *v] for k, v in tally.rows.items()]))
    for name, where in tally.positions.items():  # (none with --only trust or readers)
        where, ref = sorted(where), refs[name][0]
        total = len(ref.get("steps.jsonl") or ref["transitions.jsonl"])
        print(f"{name}: {len(where)} random kills landed with {where[0]}..{where[-1]} records on disk "
              f"(median {where[len(where) // 2]}; a clean run writes {total})")
    for line in tally.unhandled:
        print("UNHANDLED", line.replace("\n", " | "))
    if opts.work is None:
        shutil.rmtree(work, ignore_errors=True)
    print(f"campaign seconds={time.perf_counter() - start:.0f}")
    print(f"faults_injected={injected} handled={handled} lost={tally.lost} duplicated={tally.duplicated} "
          f"leaked={tally.leaked} mishandled={injected - handled}")
    return 0 if handled == injected and tally.lost == tally.duplicated == tally.leaked == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
