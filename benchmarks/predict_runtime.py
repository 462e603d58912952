"""Wall time per transition of the world-model methods, measured side by side on the same transitions.

The methods are interleaved transition by transition (each method predicts and updates on
transition i before any method sees transition i+1), so background load on a shared machine
affects every method alike and the ratios stay fair. Process CPU seconds are reported too.
On the embedded model each method gets its own llama.cpp context, so a method's prompt cache
holds only its own previous prompt, exactly as in a separate run (two methods with identical
prompts would otherwise share the KV cache and look faster than they are).

Targets (the prediction issue): ``worldevolver`` (fast preset) ≤ 1.10 × ``zero-shot`` wall time per
transition on the embedded model (the paper measured 1.41× on an H200), and ``worldevolver-memo``
faster than ``zero-shot`` while more accurate than both.

Usage: python benchmarks/predict_runtime.py [--env alfworld] [--n 40] [--methods zero-shot,worldevolver,...]
The last line reads ``ratio_worldevolver_vs_zero_shot=<float> ratio_memo_vs_zero_shot=<float>``.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import benchmark_parser, shipped_dataset, table  # noqa: E402

from worldevolver.evals.components import build_rawm_library, make_embedder, world_model_for  # noqa: E402
from worldevolver.evals.datasets.word2world import load_word2world  # noqa: E402
from worldevolver.evals.envs.registry import get_spec  # noqa: E402
from worldevolver.evals.predict import query_of, record_of  # noqa: E402
from worldevolver.lm import configure_cache, make_lm  # noqa: E402
from worldevolver.lm import local as local_lm  # noqa: E402
from worldevolver.lm.local import LocalEngine  # noqa: E402


def main() -> None:
    parser = benchmark_parser(__doc__, n=40)
    parser.add_argument("--preset", default="fast", choices=("fast", "paper"))
    parser.add_argument("--methods", default="zero-shot,worldevolver,worldevolver-memo,retrieval-copy")
    parser.add_argument("--data", default=None)
    args = parser.parse_args()
    logging.getLogger("dspy.clients.lm").setLevel(logging.ERROR)
    configure_cache("live")
    data = args.data or str(shipped_dataset(args.env))
    loaded = load_word2world(data)
    lm = make_lm(args.model, max_tokens=160)
    methods = args.methods.split(",")
    library = build_rawm_library(loaded.trajectories, make_embedder("minilm")) if "rawm-phi" in methods else None
    spec = get_spec(args.env)
    programs = {m: world_model_for(m, lm, spec, preset=args.preset, settings={}, library=library) for m in methods}
    wall = dict.fromkeys(methods, 0.0)
    cpu = dict.fromkeys(methods, 0.0)
    records = {m: [] for m in methods}
    steps = list(loaded.steps())[: args.n]
    contexts = {m: LocalEngine(args.model.split("/", 1)[1]) for m in methods} if args.model.startswith("local/") else {}
    for i, step in enumerate(steps):
        for method, program in programs.items():
            if contexts:
                local_lm._ENGINES[args.model.split("/", 1)[1]] = contexts[method]
            query = query_of(step)
            w0, c0 = time.perf_counter(), time.process_time()
            foresight = program(query)
            report = program.update(query, foresight, step.next_observation)
            wall[method] += time.perf_counter() - w0
            cpu[method] += time.process_time() - c0
            records[method].append(record_of(i, step, foresight, report))
        print(f"{i + 1}/{len(steps)}", file=sys.stderr)
    rows = []
    for method in methods:
        rs = records[method]
        n = len(rs)
        rows.append([method, n, sum(r.exact_match for r in rs) / n, sum(r.token_f1 for r in rs) / n, wall[method] / n,
                     cpu[method] / n, sum(r.usage.llm_calls + r.update_usage.llm_calls for r in rs) / n,
                     sum(r.usage.prompt_tokens for r in rs) / n, sum(r.usage.completion_tokens for r in rs) / n])
    print(f"{args.env}: first {len(steps)} transitions of {data}, {args.model}, preset {args.preset}, interleaved")
    print(table(["method", "n", "EM", "token F1", "wall s/tr", "CPU s/tr", "LLM calls/tr", "prompt tok/tr",
                 "compl. tok/tr"], rows))
    base = wall.get("zero-shot") or float("nan")
    print(f"ratio_worldevolver_vs_zero_shot={wall.get('worldevolver', float('nan')) / base:.3f} "
          f"ratio_memo_vs_zero_shot={wall.get('worldevolver-memo', float('nan')) / base:.3f}")


if __name__ == "__main__":
    main()
