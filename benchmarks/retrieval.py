"""Episodic retrieval latency: inverted index vs. a naive full-scan Jaccard.

Builds synthetic ALFWorld-like transition stores (10^4 and 10^6 records; actions such
as ``go to countertop 3`` or ``take apple 1 from fridge 1`` with varied object and
receptacle numbers) and times ``EpisodicMemory.retrieve(action, k=5)`` against a
scan that scores every stored action. The last line printed is machine-readable::

    ms_per_call_1e4=<float> speedup_vs_scan_1e4=<float> ms_per_call_1e6=<float>

The naive scan is timed on 200 queries at 10^4 and on 5 queries at 10^6 (it takes ~0.5-1 s
each there); the index is timed on 2000 queries at both sizes, after checking on 50 queries
that it returns exactly the scan's scores.

Run: ``python benchmarks/retrieval.py`` (about 1-1.5 minutes).
"""

from __future__ import annotations

import heapq
import os
import random
import time

from worldevolver.memory.episodic import EpisodicMemory, Transition
from worldevolver.text import tokens

OBJECTS = ["apple", "knife", "mug", "egg", "bread", "tomato", "potato", "lettuce", "cup", "plate", "bowl",
           "spoon", "fork", "pan", "pot", "kettle", "book", "pen", "pencil", "cd", "cellphone", "keychain",
           "alarmclock", "creditcard", "pillow", "towel", "soapbar", "spraybottle", "candle", "vase"]
RECEPS = ["countertop", "fridge", "cabinet", "drawer", "shelf", "sinkbasin", "microwave", "stoveburner",
          "diningtable", "desk", "sidetable", "garbagecan", "coffeemachine", "toaster", "bed", "safe",
          "dresser", "armchair", "sofa", "bathtubbasin"]


def make_action(rng: random.Random) -> str:
    """One ALFWorld-style action string."""
    o, r = rng.choice(OBJECTS), rng.choice(RECEPS)
    on, rn = rng.randint(1, 6), rng.randint(1, 6)
    kind = rng.random()
    # (upper bound of the draw, action), in the order the draws are tested
    forms = [(0.35, lambda: f"go to {r} {rn}"), (0.55, lambda: f"take {o} {on} from {r} {rn}"),
             (0.70, lambda: f"move {o} {on} to {r} {rn}"), (0.80, lambda: f"{rng.choice(['open', 'close'])} {r} {rn}"),
             (0.90, lambda: f"{rng.choice(['heat', 'cool', 'clean'])} {o} {on} with {r} {rn}"),
             (0.95, lambda: f"examine {r} {rn}")]
    for bound, form in forms:
        if kind < bound:
            return form()
    return rng.choice(["look", "inventory", f"use desklamp {rn}"])


def build(n: int, seed: int) -> tuple[EpisodicMemory, list[frozenset[str]]]:
    """A memory of ``n`` transitions and the token sets of its actions (for the scan)."""
    rng = random.Random(seed)
    mem = EpisodicMemory()
    sets: list[frozenset[str]] = []
    obs = "You arrive at countertop 1. On the countertop 1, you see a apple 1."
    for i in range(n):
        action = make_action(rng)
        mem.add(Transition.model_construct(observation=obs, action=action, next_observation=obs,
                                           goal="", task_type="", provenance=None))
        sets.append(frozenset(tokens(action)))
        if i % 100_000 == 0 and i:
            print(f"  built {i:,}", flush=True)
    return mem, sets


def scan(sets: list[frozenset[str]], action: str, k: int) -> list[tuple[float, int]]:
    """Naive baseline: Jaccard against every stored action, then top-k."""
    q = frozenset(tokens(action))
    scored = []
    for i, s in enumerate(sets):
        inter = len(q & s)
        if inter:
            scored.append((inter / (len(q) + len(s) - inter), i))
    return heapq.nlargest(k, scored)


def time_calls(fn, queries: list[str]) -> float:
    """Mean milliseconds per call."""
    start = time.perf_counter()
    for q in queries:
        fn(q)
    return (time.perf_counter() - start) * 1000 / len(queries)


def main() -> None:
    """Run the benchmark and print the table and the summary line."""
    k = 5
    qrng = random.Random(7)
    queries = [make_action(qrng) for _ in range(2000)]
    rows = []
    results = {}
    for n, n_scan in [(10_000, 200), (1_000_000, 5)]:
        t0 = time.perf_counter()
        mem, sets = build(n, seed=n)
        build_s = time.perf_counter() - t0
        for q in queries[:50]:  # correctness: same scores as the scan
            got = [round(r.score, 9) for r in mem.retrieve(q, k)]
            want = [round(s, 9) for s, _ in scan(sets, q, k)]
            assert got == want, (q, got, want)
        mem.retrieve(queries[0], k)
        ms = time_calls(lambda q, mem=mem: mem.retrieve(q, k), queries)
        ms_scan = time_calls(lambda q, sets=sets: scan(sets, q, k), queries[:n_scan])
        rows.append((n, mem.n_groups, build_s, ms, ms_scan, ms_scan / ms))
        results[n] = (ms, ms_scan / ms)
        del mem, sets
    print(f"load average (1 min) {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; times are wall-clock")
    print(f"{'records':>10} {'groups':>8} {'build_s':>8} {'index_ms':>10} {'scan_ms':>10} {'speedup':>9}")
    for n, g, b, ms, mss, sp in rows:
        print(f"{n:>10,} {g:>8,} {b:>8.1f} {ms:>10.4f} {mss:>10.3f} {sp:>9.1f}")
    print(f"ms_per_call_1e4={results[10_000][0]:.4f} speedup_vs_scan_1e4={results[10_000][1]:.1f} "
          f"ms_per_call_1e6={results[1_000_000][0]:.4f}")


if __name__ == "__main__":
    main()
