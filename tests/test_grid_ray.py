"""The grid on Ray (one local instance of 2 CPUs for the module): same records and tables as the serial
executor, and a chain whose worker is killed mid-run (SIGKILL at a durable write) is retried and
resumes from its checkpoint, nothing lost or duplicated."""

from __future__ import annotations

import os
from pathlib import Path

import crash_injector
import pytest
from test_grid import records_of, timeless_tables  # noqa: E402  (tests/ is on sys.path under pytest)

from worldevolver.evals.grid.chains import ChainResult, ChainSpec
from worldevolver.evals.grid.driver import run_grid
from worldevolver.evals.grid.executor import RayExecutor, SerialExecutor
from worldevolver.evals.grid.output import write_grid
from worldevolver.evals.grid.table2 import Table2Grid, table2_chains
from worldevolver.evals.grid.worker import run_chain
from worldevolver.evals.predict.config import PredictConfig
from worldevolver.evals.runs.options import ENV_TUNED
from worldevolver.memory import store

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def ray_local():
    tests = str(Path(__file__).resolve().parent)  # workers import this module's functions by name
    path = os.pathsep.join([tests, *filter(None, [os.environ.get("PYTHONPATH")])])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": path}})
    yield
    ray.shutdown()


def grid_in(out: Path) -> tuple[Table2Grid, list[ChainSpec]]:
    base = PredictConfig(env="alfworld", data="alfworld-small", method="retrieval-copy", limit=12, embedder="none",
                         out=str(out)).model_dump()
    for key in ("env", "data", "method", "order_seed", "out", *ENV_TUNED):  # each chain: its own environment's
        base.pop(key)
    grid = Table2Grid(envs=["alfworld", "scienceworld"], data=["alfworld-small", "scienceworld-small"],
                      methods=["retrieval-copy"], orders=[0, 1], base=base, out=str(out))
    return grid, table2_chains(grid)


def crash_once(spec: ChainSpec) -> ChainResult:
    """The chain's first attempt kills its own worker (SIGKILL) at the 8th durable write; the retry runs clean."""
    marker = Path(spec.out).parent / f".{spec.name}.attempts"
    marker.parent.mkdir(parents=True, exist_ok=True)
    attempts = int(marker.read_text()) if marker.exists() else 0
    marker.write_text(str(attempts + 1))
    crash_injector.install()
    if attempts == 0:
        os.environ[crash_injector.CRASH_AT_ENV] = "8"
        store.reset_write_count()
    else:
        os.environ.pop(crash_injector.CRASH_AT_ENV, None)
    return run_chain(spec)


def run(specs: list[ChainSpec], executor) -> dict[str, ChainResult]:
    try:
        return run_grid(specs, executor, progress="none")
    finally:
        executor.close()


def test_ray_gives_the_serial_records_and_tables_and_survives_killed_workers(tmp_path, ray_local):
    serial_grid, serial = grid_in(tmp_path / "serial")
    results = run(serial, SerialExecutor())
    assert all(r.status == "done" for r in results.values())
    write_grid(serial_grid.out, "table2", [serial_grid.out], grid=serial_grid, specs=serial)

    ray_grid, on_ray = grid_in(tmp_path / "ray")
    results = run(on_ray, RayExecutor(workers=2))
    assert all(r.status == "done" for r in results.values()) and len({r.pid for r in results.values()}) == 2
    write_grid(ray_grid.out, "table2", [ray_grid.out], grid=ray_grid, specs=on_ray)
    assert records_of(tmp_path / "ray") == records_of(tmp_path / "serial")
    assert timeless_tables(tmp_path / "ray") == timeless_tables(tmp_path / "serial")

    killed_grid, killed = grid_in(tmp_path / "killed")
    results = run(killed, RayExecutor(workers=2, max_retries=2, fn=crash_once))
    assert all(r.status == "done" for r in results.values()), [r.error for r in results.values()]
    attempts = [int((Path(s.out).parent / f".{s.name}.attempts").read_text()) for s in killed]
    assert attempts == [2] * len(killed)  # every chain died once mid-run and was retried
    write_grid(killed_grid.out, "table2", [killed_grid.out], grid=killed_grid, specs=killed)
    assert records_of(tmp_path / "killed") == records_of(tmp_path / "serial")  # nothing lost or duplicated
    assert timeless_tables(tmp_path / "killed") == timeless_tables(tmp_path / "serial")


def test_threaded_actors_run_several_chains_per_worker_and_survive_killed_workers(tmp_path, ray_local):
    """``--max-connections 2`` on Ray: one actor per worker, two chains at once in each; a worker killed mid-run
    (every chain in it dies) has its chains sent again, and they resume from their checkpoints."""
    serial_grid, serial = grid_in(tmp_path / "serial")
    assert all(r.status == "done" for r in run(serial, SerialExecutor()).values())
    write_grid(serial_grid.out, "table2", [serial_grid.out], grid=serial_grid, specs=serial)

    hosted_grid, hosted = grid_in(tmp_path / "hosted")
    results = run(hosted, RayExecutor(workers=2, chains_per_worker=2, max_retries=5, fn=crash_once))
    assert all(r.status == "done" for r in results.values()), [r.error for r in results.values()]
    attempts = [int((Path(s.out).parent / f".{s.name}.attempts").read_text()) for s in hosted]
    assert min(attempts) >= 2  # every chain was in a worker that died, and was sent again
    write_grid(hosted_grid.out, "table2", [hosted_grid.out], grid=hosted_grid, specs=hosted)
    assert records_of(tmp_path / "hosted") == records_of(tmp_path / "serial")  # nothing lost or duplicated
    assert timeless_tables(tmp_path / "hosted") == timeless_tables(tmp_path / "serial")
