"""``table2`` on a reduced grid with 1 and with 2 workers, side by side: wall-time speedup, identical records.

Grid: 3 methods × 2 orders × the first ``--n`` transitions of each shipped set (alfworld-small,
scienceworld-small) on the embedded model, calls live (no replay store: neither run reuses the
other's calls). Each worker count runs in its own folder. Also prints the start-up cost of the two
engines considered for ``--workers N`` on one machine: a local Ray instance and a spawn process pool
(each until 2 workers have imported the chain runner), which is the measurement behind the choice
stated in :mod:`worldevolver.evals.grid.executor`.

    python benchmarks/grid_speedup.py                 # --n 30 --workers 1,2 --out runs/bench-grid-speedup
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing
import os
import shutil
import time
from pathlib import Path

from _common import table

from worldevolver.evals.grid.chains import comparable
from worldevolver.evals.grid.driver import run_grid
from worldevolver.evals.grid.executor import make_executor
from worldevolver.evals.grid.output import GridFile, write_grid
from worldevolver.evals.grid.table2 import Table2Grid, table2_chains
from worldevolver.evals.predict.config import PredictConfig
from worldevolver.evals.runs.options import ENV_TUNED


def _import_runner(_: int) -> int:
    import worldevolver.evals.grid.worker  # noqa: F401  (what every chain needs first)

    return os.getpid()


def startup_costs(workers: int) -> list[list[object]]:
    """Seconds until ``workers`` workers have imported the chain runner, and to shut down, per engine."""
    rows = []
    start = time.perf_counter()
    with cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        pids = set(pool.map(_import_runner, range(workers * 4)))
        ready = time.perf_counter() - start
        stop = time.perf_counter()
    rows.append(["process pool (spawn)", ready, time.perf_counter() - stop, len(pids)])
    import ray

    start = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    task = ray.remote(num_cpus=1)(_import_runner)
    pids = set(ray.get([task.remote(i) for i in range(workers * 4)]))
    ready = time.perf_counter() - start
    stop = time.perf_counter()
    ray.shutdown()
    rows.append(["ray local", ready, time.perf_counter() - stop, len(pids)])
    return rows


def records(folder: Path) -> dict[str, list[dict]]:
    return {f"{p.parent.name}/{p.name}": [comparable(json.loads(line)) for line in p.read_text().splitlines()]
            for p in sorted((folder / "chains").glob("*/*.jsonl"))}


def timeless(folder: Path) -> dict[str, str]:
    grid = GridFile.model_validate_json((folder / "grid.json").read_text())
    return {k: v for k, v in grid.tables.items() if not k.startswith("Runtime")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=30, help="first N transitions of each set")
    parser.add_argument("--methods", default="zero-shot,episodic,worldevolver")
    parser.add_argument("--orders", default="0,1")
    parser.add_argument("--workers", default="1,2", help="worker counts to compare (the first is the baseline)")
    parser.add_argument("--model", default="local/gemma-3-270m")
    parser.add_argument("--out", default="runs/bench-grid-speedup")
    parser.add_argument("--keep", action="store_true", help="reuse finished folders (default: start each afresh)")
    args = parser.parse_args()
    counts = [int(w) for w in args.workers.split(",")]

    print(f"load average {os.getloadavg()} before the start-up measurement", flush=True)
    print(table(["engine", "s until workers ready", "s to stop", "worker pids"], startup_costs(max(counts))))

    base = PredictConfig(env="alfworld", data="alfworld-small", model=args.model, limit=args.n, cache_mode="live",
                         out=args.out).model_dump()
    for key in ("env", "data", "method", "order_seed", "out", *ENV_TUNED):  # each chain: its own environment's
        base.pop(key)
    rows, walls, folders = [], {}, {}
    for workers in counts:
        out = Path(args.out) / f"workers{workers}"
        if out.exists() and not args.keep:
            shutil.rmtree(out)
        grid = Table2Grid(envs=["alfworld", "scienceworld"], data=["alfworld-small", "scienceworld-small"],
                          methods=args.methods.split(","), orders=[int(o) for o in args.orders.split(",")],
                          base=base, out=str(out))
        specs = table2_chains(grid)
        load_before = f"{os.getloadavg()[0]:.2f}"
        start = time.perf_counter()
        executor = make_executor(workers)
        try:
            results = run_grid(specs, executor, progress="plain", desc=f"workers={workers}")
        finally:
            executor.close()
        walls[workers] = time.perf_counter() - start
        write_grid(out, "table2", [out], grid=grid, specs=specs, results=list(results.values()))
        folders[workers] = out
        errors = [r.error for r in results.values() if r.status == "error"]
        rows.append([workers, len(specs), sum(len(v) for k, v in records(out).items() if "transitions" in k),
                     walls[workers], load_before, f"{os.getloadavg()[0]:.2f}", len(errors)])
    baseline = counts[0]
    ref_records, ref_tables = records(folders[baseline]), timeless(folders[baseline])
    for row, workers in zip(rows, counts, strict=True):
        recs = records(folders[workers])
        differing = sum(a != b for k in ref_records for a, b in zip(ref_records[k], recs.get(k, []), strict=False))
        same_tables = timeless(folders[workers]) == ref_tables
        row += [walls[baseline] / walls[workers], recs == ref_records, differing, same_tables]
    print(table(["workers", "chains", "transitions", "wall s", "load before", "load after", "errors",
                 f"speedup vs {baseline}", "records identical", "records differing", "tables identical"], rows))
    print(f"\ntables of workers={counts[-1]}:\n" + (folders[counts[-1]] / "tables.md").read_text())


if __name__ == "__main__":
    main()
