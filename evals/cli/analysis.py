"""Analysis subcommands: ``report``, ``sweep``, ``calibrate`` and ``memory``."""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from worldevolver.evals.cli.predict import add_predict_options, failure_exit
from worldevolver.evals.envs.registry import list_envs
from worldevolver.evals.grid.chains import ChainSpec
from worldevolver.evals.predict.config import PredictConfig
from worldevolver.lm.factory import DEFAULT_MODEL
from worldevolver.options import model_from_args

if TYPE_CHECKING:
    from worldevolver.evals.scoring.summary import SweepRow


def one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200]


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def _cmd_report(args: argparse.Namespace) -> int:
    from worldevolver.evals.grid.layout import render
    from worldevolver.evals.grid.output import GridFile
    from worldevolver.evals.report.render import render_report

    runs, grids = [], []
    for run in args.runs:  # a summary that is not UTF-8 text: one line naming it
        summary, grid = Path(run) / "summary.json", Path(run) / "grid.json"
        if not summary.is_file() and grid.is_file():  # a table2 / table3 / merge folder: its tables
            try:
                grids.append(render(GridFile.model_validate_json(grid.read_bytes()).tables))
            except ValueError as exc:
                raise ValueError(f"{grid} is not a grid file: {one_line(exc)}") from exc
            continue
        if summary.is_file():
            try:
                summary.read_bytes().decode("utf-8")
            except UnicodeDecodeError as exc:
                raise ValueError(f"{summary} is not UTF-8 text (byte {exc.start}): not a run summary") from exc
        runs.append(run)
    for tables in grids:
        print(tables)
    if not runs:
        return 0
    text, paths = render_report(runs, args.plots)
    print(text)
    for path in paths:
        print(f"wrote {path}", file=sys.stderr)
    if args.html:
        from worldevolver.evals.report.html import html_page, write_html

        print(f"wrote {write_html(html_page(text, paths, runs), args.html)}", file=sys.stderr)
    return 0


def sweep_cells(methods: list[str], k_episodic: list[int], k_semantic: list[int], seeds: list[int]):
    """(method, k_ME, k_MS, seed) cells, without varying a k the method does not use (its row's memories)."""
    from worldevolver.programs.methods import method_of

    cells = []
    for method in methods:
        memories = method_of(method).memories
        for kme in k_episodic if "episodic" in memories else k_episodic[:1]:
            for kms in k_semantic if "semantic" in memories else k_semantic[:1]:
                cells.extend((method, kme, kms, seed) for seed in seeds)
    return cells


def _sd(xs: list[float]) -> float:
    return statistics.stdev(xs) if len(xs) > 1 else 0.0


def sweep_table(rows: list[SweepRow]) -> str:
    """Markdown table of a sweep: mean ± std over deployment orders per (method, k_ME, k_MS)."""
    groups: dict[tuple[str, int, int], list[SweepRow]] = {}
    for r in rows:
        groups.setdefault((r.method, r.k_episodic, r.k_semantic), []).append(r)
    table = ["| method | k_ME | k_MS | orders | EM mean ± std | F1 mean ± std | s/transition |", "|" + "---|" * 7]
    for (method, kme, kms), rs in groups.items():
        em = [r.exact_match for r in rs]
        f1 = [r.token_f1_mean for r in rs]
        table.append(f"| {method} | {kme} | {kms} | {len(rs)} | {100 * statistics.mean(em):.2f} ± {100 * _sd(em):.2f} "
                     f"| {100 * statistics.mean(f1):.2f} ± {100 * _sd(f1):.2f} "
                     f"| {statistics.mean(r.seconds_per_transition or 0 for r in rs):.2f} |")
    return "\n".join(table)


def sweep_chains(args: argparse.Namespace) -> list[ChainSpec]:
    """The sweep's cells as grid chains, each in ``OUT/<method>-kme<k>-kms<k>-seed<seed>`` (as before the grid)."""
    cells = sweep_cells(args.methods.split(","), _ints(args.k_episodic_grid), _ints(args.k_semantic_grid),
                        _ints(args.order_seeds))
    specs = []
    for method, kme, kms, seed in cells:
        name = f"{method}-kme{kme}-kms{kms}-seed{seed}"
        cfg = model_from_args(PredictConfig, args, method=method, k_episodic=kme, k_semantic=kms, order_seed=seed,
                              out=str(Path(args.out) / name))
        specs.append(ChainSpec(kind="predict", name=name, group=f"{method}-kme{kme}-kms{kms}", config=cfg))
    return specs


def _cmd_sweep(args: argparse.Namespace) -> int:
    """The sweep as a grid of prediction chains (serial, or ``--workers N`` on Ray); its table and summary."""
    from worldevolver.evals.grid.driver import finished_result, run_grid, stop_on_errors
    from worldevolver.evals.grid.executor import make_executor
    from worldevolver.evals.runs.folder import RunDir
    from worldevolver.evals.scoring.summary import SweepRow, SweepSummary

    out = RunDir(args.out)
    specs = sweep_chains(args)
    executor = make_executor(args.workers, args.ray_address, args.max_retries,
                             work=any(finished_result(s) is None for s in specs),
                             max_connections=specs[0].config.max_connections if specs else 1)
    try:
        results = run_grid(specs, executor, progress=args.progress, desc="sweep")  # its cells: none
    finally:
        executor.close()
    stop_on_errors(list(results.values()), args.out)  # a chain that could not finish: exit 2, finished ones kept
    rows = []
    failed = sum(r.failures for r in results.values())
    for spec in specs:
        summary = json.loads((Path(spec.out) / "summary.json").read_text(encoding="utf-8"))
        cfg = spec.config
        rows.append(SweepRow(method=cfg.method, k_episodic=cfg.k_episodic, k_semantic=cfg.k_semantic,
                             order_seed=cfg.order_seed, n=summary["n"], exact_match=summary["exact_match"],
                             token_f1_mean=summary["token_f1_mean"],
                             seconds_per_transition=summary["cost"]["seconds_per_transition"]))
    text = sweep_table(rows)
    out.write_summary(SweepSummary(rows=rows, table=text))
    print(text)
    print(f"failures: {failed} failed prediction(s) over {len(specs)} run(s)")
    return failure_exit(failed, "prediction(s)", args.allow_failures, None)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from worldevolver.evals.runs.records import read_jsonl
    from worldevolver.evals.runs.spec import cell_key
    from worldevolver.evals.scoring.metrics import choose_tau
    from worldevolver.memory.store import write_json_atomic

    records, _ = read_jsonl(Path(args.run) / "transitions.jsonl")
    if not records:
        raise SystemExit(f"no transition records in {args.run}")
    tau = choose_tau([r.foresight.confidence for r in records], [r.token_f1 for r in records], args.target_f1,
                     min_retained=args.min_retained)
    path = Path(args.out)
    table = json.loads(path.read_text()) if path.exists() else {}
    key = cell_key(args.env, args.agent, args.model)
    table[key] = {"tau": tau, "rule": f"lowest tau whose retained set keeps mean token F1 >= {args.target_f1}",
                  "target_f1": args.target_f1, "min_retained": args.min_retained, "run": str(args.run),
                  "n": len(records)}
    write_json_atomic(path, table)
    print(json.dumps({key: table[key]}, indent=2))
    return 0 if tau is not None else 1


def printable(text: object, limit: int | None = None) -> str:
    """``text`` safe for a terminal: control and other non-printable characters (escape sequences, bidi
    overrides) shown as escapes, never sent raw; cut to ``limit`` characters first."""
    raw = str(text) if limit is None else str(text)[:limit]
    return "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in raw)


def _cmd_memory(args: argparse.Namespace) -> int:
    from worldevolver.memory.episodic import EPISODIC_FORMAT, EpisodicMemory
    from worldevolver.memory.semantic import SEMANTIC_FORMAT, SemanticMemory
    from worldevolver.memory.store import MemoryFileError, read_envelope

    path = Path(args.file)
    envelope = read_envelope(path)  # missing, not UTF-8, not JSON, not a memory file: one line naming it
    if envelope.format not in (EPISODIC_FORMAT, SEMANTIC_FORMAT):
        raise MemoryFileError(f"{path} holds format {envelope.format!r}, not an episodic or semantic memory")
    kind = "semantic" if envelope.format == SEMANTIC_FORMAT else "episodic"
    memory = SemanticMemory.load(path) if kind == "semantic" else EpisodicMemory.load(path)  # validated
    if args.action == "inspect":
        if isinstance(memory, SemanticMemory):
            print(f"{printable(path)}: semantic memory, {len(memory)} rule(s), {len(memory.pending)} pending")
            for r in sorted(memory.rules, key=lambda r: -r.evidence):
                state = "shown" if r.evidence > 0 else "hidden"
                print(f"  [{r.evidence:+.3f} {state}] {printable(r.key)}: {printable(r.text)} "
                      f"(+{r.n_support} / -{r.n_contradict}, emitted {r.n_emitted}x)")
        else:
            print(f"{printable(path)}: episodic memory, {len(memory)} transition(s)")
            for t in memory.records[-args.last:] if args.last > 0 else ():
                print(f"  {printable(repr(t.action))} -> {printable(repr(t.next_observation[:100]))}")
    elif args.action == "export":
        payload = envelope.payload if kind == "semantic" else {
            "transitions": [t.model_dump(mode="json") for t in memory.records]}
        print(json.dumps(payload, indent=2, ensure_ascii=True))
    elif args.action == "reset":
        if isinstance(memory, SemanticMemory):
            SemanticMemory(env=memory.env, k_ms=memory.k_ms).save(path)
        else:
            EpisodicMemory().save(path)
        print(f"reset {printable(path)}")
    return 0


def configure(name: str, parser: argparse.ArgumentParser) -> None:
    """The options of ``report``, ``sweep``, ``calibrate`` or ``memory`` (``name``)."""
    {"report": _report_options, "sweep": _sweep_options, "calibrate": _calibrate_options,
     "memory": _memory_options}[name](parser)


def _report_options(report: argparse.ArgumentParser) -> None:
    report.add_argument("runs", nargs="+", help="run folders holding summary.json")
    report.add_argument("--plots", default=None, help="folder for the PNG plots (default: the first run)")
    report.add_argument("--html", default=None, metavar="OUT.html",
                        help="also write one self-contained HTML page of every table and figure")
    report.set_defaults(func=_cmd_report)


def _sweep_options(sweep: argparse.ArgumentParser) -> None:
    sweep.add_argument("--methods", default="episodic,semantic", help="comma-separated world models")
    sweep.add_argument("--k-episodic-grid", default="1,3,5", help="k_ME values (for methods with M_E)")
    sweep.add_argument("--k-semantic-grid", default="1,2,4", help="k_MS values (for methods with M_S)")
    sweep.add_argument("--order-seeds", default="0", help="deployment-order seeds, e.g. 0,1,2,3,4")
    sweep.add_argument("--out", default="runs/sweep")
    sweep.add_argument("--workers", type=int, default=1, help="parallel cells on a local Ray instance (1: serial)")
    sweep.add_argument("--ray-address", default=None, help="run on an existing Ray cluster")
    sweep.add_argument("--max-retries", type=int, default=3, help="retries of a cell whose worker died")
    add_predict_options(sweep, exclude=("method", "out"))
    sweep.set_defaults(func=_cmd_sweep)


def _calibrate_options(calibrate: argparse.ArgumentParser) -> None:
    calibrate.add_argument("run", help="a predict run folder (its transitions.jsonl)")
    calibrate.add_argument("--env", required=True, choices=list_envs())
    calibrate.add_argument("--agent", required=True, choices=("react", "reflact"))
    calibrate.add_argument("--model", default=DEFAULT_MODEL, help="the backbone of the cell (the tau file's key)")
    calibrate.add_argument("--target-f1", type=float, default=0.8, help="mean token F1 the retained set must keep")
    calibrate.add_argument("--min-retained", type=int, default=10, help="at least this many predictions retained")
    calibrate.add_argument("--out", default="runs/taus.json", help="tau file that plan --tau-file reads")
    calibrate.set_defaults(func=_cmd_calibrate)


def _memory_options(memory: argparse.ArgumentParser) -> None:
    memory.add_argument("action", choices=("inspect", "export", "reset"))
    memory.add_argument("file", help="episodic.json or semantic.json")
    memory.add_argument("--last", type=int, default=10, help="inspect: show the last N transitions")
    memory.set_defaults(func=_cmd_memory)
