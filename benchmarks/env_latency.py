#!/usr/bin/env python
"""Simulator latency: start-up, reset and step times for both environments, and build rate.

Usage: python benchmarks/env_latency.py [--games 3] [--steps 10] [--build-n 3]
Prints one table (milliseconds unless noted).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

from worldevolver.evals.datasets.builder import BuildConfig, build_transitions, make_env
from worldevolver.evals.envs.base import TextEnv

SPLITS = {"alfworld": "valid_seen", "scienceworld": "dev"}


def _timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def measure(name: str, games: int, steps: int, build_n: int) -> dict[str, float]:
    """Start-up, median reset and step latency over ``games`` tasks, and the builder's rate."""
    holder: list[TextEnv] = []
    startup = _timed(lambda: holder.append(make_env(name)))  # type: ignore[arg-type]
    env = holder[0]
    try:
        if name == "scienceworld":
            names = env.task_names()[:games]  # type: ignore[attr-defined]
            tasks = [f"{n}:{env.variations(n, 'dev')[0]}" for n in names]  # type: ignore[attr-defined]
        else:
            tasks = env.list_tasks(SPLITS[name])[:games]
        resets, step_times = [], []
        for task in tasks:
            resets.append(_timed(lambda t=task: env.reset(t)))
            for action in env.expert_plan()[:steps]:
                step_times.append(_timed(lambda a=action: env.step(a)))
        split = SPLITS[name]
        config = BuildConfig(env=name, split=split, n=build_n, seed=0, max_steps=30)  # type: ignore[arg-type]
        t0 = time.perf_counter()
        built = build_transitions(config, env=env, progress=False)
        rate = sum(len(t) for t in built) / (time.perf_counter() - t0)
    finally:
        env.close()
    return {
        "startup_s": startup,
        "reset_ms": 1000 * statistics.median(resets),
        "step_ms": 1000 * statistics.median(step_times),
        "step_p90_ms": 1000 * statistics.quantiles(step_times, n=10)[-1] if len(step_times) > 1 else 0.0,
        "build_rate": rate,
    }


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--games", type=int, default=3)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--build-n", type=int, default=3)
    args = parser.parse_args()
    header = (
        f"{'env':<13} {'start-up s':>10} {'reset ms':>9} {'step ms':>8} {'step p90':>9} {'build tr/s':>10}"
    )
    rows = [header, "-" * len(header)]
    for name in ("alfworld", "scienceworld"):
        m = measure(name, args.games, args.steps, args.build_n)
        rows.append(
            f"{name:<13} {m['startup_s']:>10.2f} {m['reset_ms']:>9.0f} {m['step_ms']:>8.0f} "
            f"{m['step_p90_ms']:>9.0f} {m['build_rate']:>10.1f}"
        )
    print("\n".join(rows))


if __name__ == "__main__":
    main()
