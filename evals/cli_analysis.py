"""Analysis subcommands: ``report``, ``sweep``, ``calibrate`` and ``memory``."""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from worldevolver.evals.cli_predict import add_predict_options
from worldevolver.evals.envs.registry import list_envs
from worldevolver.evals.predict import PredictConfig, PredictRun
from worldevolver.evals.runs import RunDir
from worldevolver.evals.summary import SweepRow, SweepSummary
from worldevolver.lm.factory import DEFAULT_MODEL
from worldevolver.memory.store import write_json_atomic
from worldevolver.options import model_from_args


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def _cmd_report(args: argparse.Namespace) -> int:
    from worldevolver.evals.report import render_report

    text, paths = render_report(args.runs, args.plots)
    print(text)
    for path in paths:
        print(f"wrote {path}", file=sys.stderr)
    return 0


def sweep_cells(methods: list[str], k_episodic: list[int], k_semantic: list[int], seeds: list[int]):
    """(method, k_ME, k_MS, seed) cells, without varying a k the method does not use."""
    uses_me = {"episodic", "worldevolver", "worldevolver-memo", "retrieval-copy"}
    uses_ms = {"semantic", "worldevolver", "worldevolver-memo"}
    cells = []
    for method in methods:
        for kme in k_episodic if method in uses_me else k_episodic[:1]:
            for kms in k_semantic if method in uses_ms else k_semantic[:1]:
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


def _cmd_sweep(args: argparse.Namespace) -> int:
    out = RunDir(args.out)
    rows = []
    cells = sweep_cells(args.methods.split(","), _ints(args.k_episodic_grid), _ints(args.k_semantic_grid),
                        _ints(args.order_seeds))
    for i, (method, kme, kms, seed) in enumerate(cells, start=1):
        print(f"[{i}/{len(cells)}] {method} k_ME={kme} k_MS={kms} order_seed={seed}", file=sys.stderr)
        cfg = model_from_args(PredictConfig, args, method=method, k_episodic=kme, k_semantic=kms, order_seed=seed,
                              out=str(out / f"{method}-kme{kme}-kms{kms}-seed{seed}"))
        summary = PredictRun(cfg).run()
        rows.append(SweepRow(method=method, k_episodic=kme, k_semantic=kms, order_seed=seed, n=summary["n"],
                             exact_match=summary["exact_match"], token_f1_mean=summary["token_f1_mean"],
                             seconds_per_transition=summary["cost"]["seconds_per_transition"]))
    text = sweep_table(rows)
    out.write_summary(SweepSummary(rows=rows, table=text))
    print(text)
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from worldevolver.evals.metrics import choose_tau
    from worldevolver.evals.plan import cell_key
    from worldevolver.evals.records import read_jsonl

    records, _ = read_jsonl(Path(args.run) / "transitions.jsonl")
    if not records:
        raise SystemExit(f"no transition records in {args.run}")
    tau = choose_tau([r.confidence for r in records], [r.token_f1 for r in records], args.target_f1,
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


def _cmd_memory(args: argparse.Namespace) -> int:
    from worldevolver.memory.store import load_json

    path = Path(args.file)
    kind = "semantic" if "semantic" in json.loads(path.read_text()).get("format", "") else "episodic"
    payload = load_json(path, f"worldevolver.{kind}")
    if args.action == "inspect":
        if kind == "semantic":
            rules = payload.get("rules", [])
            print(f"{path}: semantic memory, {len(rules)} rule(s), {len(payload.get('pending', []))} pending")
            for r in sorted(rules, key=lambda r: -r["evidence"]):
                state = "shown" if r["evidence"] > 0 else "hidden"
                print(f"  [{r['evidence']:+.3f} {state}] {r['key']}: {r['text']} "
                      f"(+{r['n_support']} / -{r['n_contradict']}, emitted {r['n_emitted']}x)")
        else:
            items = payload.get("transitions", [])
            print(f"{path}: episodic memory, {len(items)} transition(s)")
            for t in items[-args.last:]:
                print(f"  {t['action']!r} -> {t['next_observation'][:100]!r}")
    elif args.action == "export":
        print(json.dumps(payload, indent=2, ensure_ascii=False))
    elif args.action == "reset":
        from worldevolver.memory.episodic import EpisodicMemory
        from worldevolver.memory.semantic import SemanticMemory

        if kind == "semantic":
            SemanticMemory(env=payload.get("env", ""), k_ms=payload.get("k_ms", 1)).save(path)
        else:
            EpisodicMemory().save(path)
        print(f"reset {path}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``report``, ``sweep``, ``calibrate`` and ``memory`` to the main CLI."""
    report = subparsers.add_parser("report", help="paper-style tables and PNG plots for run folders")
    report.add_argument("runs", nargs="+", help="run folders holding summary.json")
    report.add_argument("--plots", default=None, help="folder for the PNG plots (default: the first run)")
    report.set_defaults(func=_cmd_report)

    sweep = subparsers.add_parser("sweep", help="grid of methods x k_ME x k_MS x order seeds, one table")
    sweep.add_argument("--methods", default="episodic,semantic", help="comma-separated world models")
    sweep.add_argument("--k-episodic-grid", default="1,3,5", help="k_ME values (for methods with M_E)")
    sweep.add_argument("--k-semantic-grid", default="1,2,4", help="k_MS values (for methods with M_S)")
    sweep.add_argument("--order-seeds", default="0", help="deployment-order seeds, e.g. 0,1,2,3,4")
    sweep.add_argument("--out", default="runs/sweep")
    add_predict_options(sweep, exclude=("method", "out"))
    sweep.set_defaults(func=_cmd_sweep)

    calibrate = subparsers.add_parser("calibrate", help="choose tau for a cell from a prediction run")
    calibrate.add_argument("run", help="a predict run folder (its transitions.jsonl)")
    calibrate.add_argument("--env", required=True, choices=list_envs())
    calibrate.add_argument("--agent", required=True, choices=("react", "reflact"))
    calibrate.add_argument("--model", default=DEFAULT_MODEL, help="the backbone of the cell (the tau file's key)")
    calibrate.add_argument("--target-f1", type=float, default=0.8, help="mean token F1 the retained set must keep")
    calibrate.add_argument("--min-retained", type=int, default=10, help="at least this many predictions retained")
    calibrate.add_argument("--out", default="runs/taus.json", help="tau file that plan --tau-file reads")
    calibrate.set_defaults(func=_cmd_calibrate)

    memory = subparsers.add_parser("memory", help="inspect, export or reset a saved memory file")
    memory.add_argument("action", choices=("inspect", "export", "reset"))
    memory.add_argument("file", help="episodic.json or semantic.json")
    memory.add_argument("--last", type=int, default=10, help="inspect: show the last N transitions")
    memory.set_defaults(func=_cmd_memory)
