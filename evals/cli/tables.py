"""``table2``, ``table3`` and ``merge``: the paper's tables, one command each, on a grid of chains.

Each table command builds its chains (:mod:`worldevolver.evals.grid`), runs the missing ones on
``--workers N`` local Ray workers (serially for 1) or on the cluster at ``--ray-address``, then
writes ``DIR/grid.json`` and ``DIR/tables.md`` and prints the tables. A second call finishes what
is missing and recomputes them; ``merge DIR…`` recomputes them from any chain folders.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from worldevolver.evals.cli.predict import add_no_progress, add_predict_options, failure_exit
from worldevolver.evals.grid.chains import ChainResult, ChainSpec, split_list
from worldevolver.evals.grid.layout import render
from worldevolver.evals.plan.config import PlanConfig
from worldevolver.evals.predict.config import PredictConfig
from worldevolver.options import add_lm_options, add_model_options, model_from_args

PAPER_METHODS = "zero-shot,rawm-phi,itp-i,episodic,semantic,worldevolver"
PAPER_K_EPISODIC = 5
"""table2's main k_ME when --k-episodic is not given, under either preset: the paper's Table 2 setting."""
PAPER_SETTINGS = "none,zero-shot,rawm-phi,itp-i,episodic,semantic,worldevolver"


def ints(text: str | None) -> list[int]:
    """Comma-separated integers."""
    try:
        return [int(x) for x in split_list(text)]
    except ValueError as exc:
        raise ValueError(f"not a comma-separated list of integers: {text!r}") from exc


def add_grid_options(parser: argparse.ArgumentParser, out: str) -> None:
    """Where and how a grid runs."""
    parser.add_argument("--workers", type=int, default=1, help="parallel chains on a local Ray instance (1: serial)")
    parser.add_argument("--ray-address", default=None, help="run on an existing Ray cluster (ray start --head)")
    parser.add_argument("--max-retries", type=int, default=3, help="retries of a chain whose worker died")
    parser.add_argument("--api-base", default=None,
                        help="endpoint(s), comma-separated: each chain is pinned to one by a stable hash of its name")
    parser.add_argument("--out", default=out, help="grid folder (chains under DIR/chains)")


def run_and_write(command: str, grid: Any, specs: list[ChainSpec], args: argparse.Namespace,
                  main_k: tuple[int, int] | None = None) -> int:
    """Run the missing chains, write grid.json and tables.md, print the tables; the exit code."""
    from worldevolver.evals.grid.driver import finished_result, run_grid
    from worldevolver.evals.grid.executor import make_executor
    from worldevolver.evals.grid.output import write_grid
    from worldevolver.evals.runs.folder import RunDir

    with RunDir(grid.out).lock():  # one driver per grid folder
        executor = make_executor(args.workers, args.ray_address, args.max_retries,
                                 work=any(finished_result(s) is None for s in specs),
                                 max_connections=args.max_connections)
        try:
            results = run_grid(specs, executor, progress=args.progress, desc=command)  # chains: none
        finally:
            executor.close()
        written = write_grid(grid.out, command, [grid.out], grid=grid, specs=specs, results=list(results.values()),
                             main_k=main_k)
    print(render(written.tables) if written.tables else "no finished chains")
    print(f"wrote {grid.out}/tables.md and {grid.out}/grid.json ({written.n_chains_in_tables} of {len(specs)} "
          f"chain(s) in the tables)", file=sys.stderr)
    return exit_code(list(results.values()), args.allow_failures, grid.out)


def exit_code(results: list[ChainResult], allow_failures: bool, out: str) -> int:
    """2 when a chain could not finish (the first error named), else 1 for failed predictions or steps."""
    from worldevolver.evals.grid.driver import stop_on_errors

    stop_on_errors(results, out)
    return failure_exit(sum(r.failures for r in results), "prediction(s) or step(s)", allow_failures, None)


def unset_env_defaults(args: argparse.Namespace) -> list[str]:
    """The options left unset whose ``fast`` default is each environment's own: a grid's chains resolve them
    for their environment, not the first one's."""
    from worldevolver.evals.runs.options import ENV_TUNED

    return [key for key in ENV_TUNED if getattr(args, key, None) is None]


def _cmd_table2(args: argparse.Namespace) -> int:
    from worldevolver.evals.grid.table2 import Table2Grid, table2_chains

    envs = split_list(args.env)
    data = split_list(args.data) or [f"{env}-small" for env in envs]
    if not envs:
        raise ValueError("--env names no environment")
    endpoints = split_list(args.api_base)
    base = model_from_args(PredictConfig, args, env=envs[0], data=data[0], api_base=endpoints[0] if endpoints else None,
                           out=args.out).model_dump()
    for key in ("env", "data", "method", "order_seed", "out", *unset_env_defaults(args)):
        base.pop(key)
    grid = Table2Grid(envs=envs, data=data, methods=split_list(args.methods), orders=ints(args.orders),
                      k_episodic_grid=ints(args.k_episodic_grid), k_semantic_grid=ints(args.k_semantic_grid),
                      k_sweep=args.k_sweep,
                      api_bases=endpoints, base=base, out=args.out)
    main_k = (base.get("k_episodic", PAPER_K_EPISODIC), base["k_semantic"])
    return run_and_write("table2", grid, table2_chains(grid), args, main_k=main_k)


def _cmd_table3(args: argparse.Namespace) -> int:
    from worldevolver.evals.grid.table3 import Table3Grid, table3_chains

    envs = split_list(args.env)
    if not envs:
        raise ValueError("--env names no environment")
    endpoints = split_list(args.api_base)
    base = model_from_args(PlanConfig, args, env=envs[0], api_base=endpoints[0] if endpoints else None,
                           out=args.out, reset="none").model_dump()  # the grid's --reset may be "both"
    for key in ("env", "agent", "world_model", "foresight", "reset", "out", *unset_env_defaults(args)):
        base.pop(key)
    runs = base.pop("runs")  # complete runs of the whole grid: each chain is one run's
    grid = Table3Grid(envs=envs, agents=split_list(args.agent), world_models=split_list(args.world_models),
                      noft=args.noft, reset=args.reset, runs=runs, api_bases=endpoints, base=base,
                      out=args.out)
    return run_and_write("table3", grid, table3_chains(grid), args)


def _cmd_merge(args: argparse.Namespace) -> int:
    from worldevolver.evals.grid.output import write_grid

    written = write_grid(args.out, "merge", args.dirs, main_k=(args.k_episodic, args.k_semantic))
    print(render(written.tables) if written.tables else "no finished chains")
    print(f"wrote {args.out}/tables.md and {args.out}/grid.json from {written.n_chains_in_tables} chain(s); "
          f"{len(written.unfinished)} unfinished", file=sys.stderr)
    return 0 if written.n_chains_in_tables else 2


def configure(name: str, parser: argparse.ArgumentParser) -> None:
    """The options of ``table2``, ``table3`` or ``merge`` (``name``)."""
    {"table2": _table2_options, "table3": _table3_options, "merge": _merge_options}[name](parser)


def _table2_options(t2: argparse.ArgumentParser) -> None:
    t2.add_argument("--env", required=True, help="environments, comma-separated (alfworld,scienceworld)")
    t2.add_argument("--data", default=None, help="one transition set per environment (default: <env>-small)")
    t2.add_argument("--methods", default=PAPER_METHODS, help="world models, comma-separated (the table's rows)")
    t2.add_argument("--orders", default="0,1,2,3,4", help="deployment-order seeds")
    t2.add_argument("--k-episodic-grid", default="", help="k_ME values for the k sweep (methods with M_E)")
    t2.add_argument("--k-semantic-grid", default="", help="k_MS values for the k sweep (methods with M_S)")
    t2.add_argument("--k-sweep", choices=("one-factor", "cross"), default="one-factor",
                    help="one-factor: each k over its grid at the other's base value (the paper's two sweeps); "
                         "cross: every (k_ME, k_MS) pair")
    add_grid_options(t2, "runs/table2")
    add_predict_options(t2, exclude=("env", "data", "method", "order_seed", "out", "api_base"))
    t2.set_defaults(func=_cmd_table2)


def _table3_options(t3: argparse.ArgumentParser) -> None:
    t3.add_argument("--env", required=True, help="environments, comma-separated")
    t3.add_argument("--agent", default="react,reflact", help="agents, comma-separated (any registered agent)")
    t3.add_argument("--world-models", default=PAPER_SETTINGS,
                    help="settings, comma-separated: none or a world model; <method>-noft shows every prediction")
    t3.add_argument("--noft", action=argparse.BooleanOptionalAction, default=True,
                    help="also run each gated method (worldevolver) with every prediction shown (w/o F_t)")
    t3.add_argument("--reset", choices=("none", "task", "both"), default="none",
                    help="task: clear memories before each task (the reset control); both: run both")

    add_grid_options(t3, "runs/table3")
    add_model_options(t3, PlanConfig, exclude=("env", "agent", "world_model", "foresight", "reset", "out",
                                               "api_base"))
    add_no_progress(t3)
    add_lm_options(t3, exclude=(*PlanConfig.model_fields, "max_tokens"))
    t3.set_defaults(func=_cmd_table3)


def _merge_options(merge: argparse.ArgumentParser) -> None:
    merge.add_argument("dirs", nargs="+", help="grid folders (or chain folders) to merge")
    merge.add_argument("--out", required=True, help="folder for the merged grid.json and tables.md")
    merge.add_argument("--k-episodic", type=int, default=5, help="the k_ME of the main table's rows")
    merge.add_argument("--k-semantic", type=int, default=1, help="the k_MS of the main table's rows")
    merge.set_defaults(func=_cmd_merge)
