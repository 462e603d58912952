"""Wall time per transition of the world-model methods and decoders, measured side by side on the same transitions.

The methods are interleaved transition by transition (each method predicts and updates on
transition i before any method sees transition i+1), so background load on a shared machine
affects every method alike and the ratios stay fair; the order of the decoders alternates from one
transition to the next. Process CPU seconds are reported too. On the embedded model each
(method, decoder) pair gets its own llama.cpp context, so a context's prompt cache holds only its
own previous prompt, exactly as in a separate run (two methods with identical prompts would
otherwise share the KV cache and look faster than they are).

Decoders (``--decoders``, the LM option ``decoder``): ``default``, what a user runs (the product's
plain decoder on its default context: flash attention off), ``plain`` (llama.cpp's loop) and ``lookup``
(prompt-lookup decoding, :mod:`worldevolver.lm.lookup_decoding`: 3 draft tokens, one after a rejected
first draft), both on contexts with flash attention (which lookup needs to be exact); ``lookup-d6`` is
lookup with 6 draft tokens and no back-off (the first setting tried); ``plain-noflash`` is plain
decoding on a context without flash attention.
Per method the table gives EM, time per transition, time per exact match, the reused share of
prompt tokens (KV-cache prefix reuse), the accepted share of drafted tokens; then plain-vs-lookup
speed-up and output identity.

Targets (issue 17, long-observation sets ``scienceworld-test-long`` and ``alfworld-unseen-long``):
``worldevolver`` (fast preset) ≤ 1.50 × ``zero-shot`` wall time per transition on ScienceWorld and
≤ 1.00 × on ALFWorld on the same decoder; ``worldevolver-memo`` ≤ 1.00 × on both; plain and lookup
give identical outputs.

An interrupt (Ctrl-C, ``kill -INT``) prints the tables over the transitions every cell finished.

Usage: python benchmarks/predict_runtime.py --env scienceworld --data scienceworld-test-long --n 30
The last lines read ``<decoder>: ratio_worldevolver_vs_zero_shot=<float> ratio_memo_vs_zero_shot=<float>``.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import benchmark_parser, shipped_dataset, table  # noqa: E402

from worldevolver.evals.assembly.build import build_rawm_library, make_embedder, world_model  # noqa: E402
from worldevolver.evals.datasets.names import resolve_data  # noqa: E402
from worldevolver.evals.datasets.word2world import load_word2world  # noqa: E402
from worldevolver.evals.predict.run import query_of, record_of  # noqa: E402
from worldevolver.lm import configure_cache, make_lm  # noqa: E402
from worldevolver.lm import local as local_lm  # noqa: E402
from worldevolver.lm.local import LocalEngine  # noqa: E402


def _settings(text: str) -> dict[str, str]:
    return dict(kv.split("=", 1) for kv in text.split(",") if kv)


DECODER_CELLS = {  # name -> (decoder, flash attention (None: the product's choice), draft tokens, back-off)
    "default": ("plain", None, 3, True),
    "plain": ("plain", True, 3, True), "lookup": ("lookup", True, 3, True),
    "lookup-d6": ("lookup", True, 6, False), "plain-noflash": ("plain", False, 3, True),
}


def _engine(name: str, cell: str) -> LocalEngine:
    decoder, flash, n_draft, back_off = DECODER_CELLS[cell]
    return LocalEngine(name, decoder=decoder, flash_attn=flash, n_draft=n_draft, back_off=back_off)


def _ratio(a: float, b: float) -> float:
    return a / b if b else float("nan")


def main() -> None:
    parser = benchmark_parser(__doc__, n=40)
    parser.add_argument("--preset", default="fast", choices=("fast", "paper"))
    parser.add_argument("--methods", default="zero-shot,worldevolver,worldevolver-memo,retrieval-copy")
    parser.add_argument("--decoders", default="default,lookup",
                        help=f"comma-separated, of: {', '.join(DECODER_CELLS)}")
    parser.add_argument("--data", default=None, help="a Word2World file or a shipped set (scienceworld-test-long, …)")
    parser.add_argument("--settings", default="", help="world-model settings as k=v,k=v (e.g. k_episodic=1)")
    parser.add_argument("--variant", action="append", default=[],
                        help="[METHOD+METHOD/]LABEL:k=v,k=v adds the cells METHOD[LABEL] (for the methods named, "
                             "else each of --variant-methods) with these settings on top of --settings, e.g. "
                             "obs12:card_observation_words=12 or worldevolver-memo/agree1:memo_min_agree=1; "
                             "repeatable")
    parser.add_argument("--variant-methods", default="worldevolver,worldevolver-memo")
    args = parser.parse_args()
    signal.signal(signal.SIGINT, signal.default_int_handler)  # also when started in the background
    logging.getLogger("dspy.clients.lm").setLevel(logging.ERROR)
    configure_cache("live")
    data = resolve_data(args.data) if args.data else str(shipped_dataset(args.env))
    loaded = load_word2world(data)
    methods, decoders = args.methods.split(","), args.decoders.split(",")
    local = args.model.startswith("local/")
    if not local and not set(decoders) <= {"plain", "default"}:
        raise SystemExit("--decoders other than default and plain need a local/ model")
    if unknown := set(decoders) - set(DECODER_CELLS):
        raise SystemExit(f"unknown decoder(s) {', '.join(sorted(unknown))}; choose from {', '.join(DECODER_CELLS)}")
    settings = _settings(args.settings)
    variants = {}  # cell name -> (method, settings)
    for m in methods:
        variants[m] = (m, settings)
    for spec_text in args.variant:
        label, _, extra = spec_text.partition(":")
        targets, _, label = label.rpartition("/")
        for m in (targets.split("+") if targets else args.variant_methods.split(",")):
            variants[f"{m}[{label}]"] = (m, {**settings, **_settings(extra)})
    methods = list(variants)
    library = build_rawm_library(loaded.trajectories, make_embedder("minilm")) if "rawm-phi" in methods else None
    cells = [(m, d) for m in methods for d in decoders]
    programs = {}
    for d in decoders:
        lm = make_lm(args.model, max_tokens=160, decoder=DECODER_CELLS[d][0])
        for m, (method, values) in variants.items():
            programs[m, d] = world_model(method, lm, env=args.env, preset=args.preset, library=library, **values)
    name = args.model.split("/", 1)[-1]
    contexts = {c: _engine(name, c[1]) for c in cells} if local else {}
    for engine in contexts.values():
        engine.generate("warm-up", max_tokens=1)  # load the model outside the timed section
        engine.lookup_stats, engine.prompt_tokens_seen, engine.prompt_tokens_reused = type(engine.lookup_stats)(), 0, 0
    wall: dict[tuple[str, str], list[float]] = {c: [] for c in cells}
    cpu: dict[tuple[str, str], list[float]] = {c: [] for c in cells}
    records = {c: [] for c in cells}
    steps = list(loaded.steps())[: args.n]
    done = 0
    try:
        for i, step in enumerate(steps):
            order = decoders if i % 2 == 0 else decoders[::-1]
            for d in order:
                for m in methods:
                    if contexts:
                        local_lm._ENGINES[name] = contexts[m, d]
                    query = query_of(step)
                    w0, c0 = time.perf_counter(), time.process_time()
                    foresight = programs[m, d](query)
                    report = programs[m, d].update(query, foresight, step.next_observation)
                    wall[m, d].append(time.perf_counter() - w0)
                    cpu[m, d].append(time.process_time() - c0)
                    records[m, d].append(record_of(i, step, foresight, report))
            done = i + 1
            print(f"{done}/{len(steps)} load {os.getloadavg()[0]:.2f}", file=sys.stderr)
    except KeyboardInterrupt:  # report the transitions every cell finished
        print(f"interrupted: reporting the first {done} transitions", file=sys.stderr)
    for c in cells:
        wall[c], cpu[c], records[c] = wall[c][:done], cpu[c][:done], records[c][:done]
    wall = {c: sum(v) for c, v in wall.items()}
    cpu = {c: sum(v) for c, v in cpu.items()}
    steps = steps[:done]
    rows = []
    for m, d in cells:
        rs, n = records[m, d], max(len(records[m, d]), 1)
        hits = sum(r.exact_match for r in rs)
        engine = contexts.get((m, d))
        prompt = sum(r.foresight.usage.prompt_tokens + r.update.usage.prompt_tokens for r in rs)
        reused = sum(r.foresight.usage.cached_prompt_tokens + r.update.usage.cached_prompt_tokens for r in rs)
        stats = engine.lookup_stats if engine else None
        rows.append([m, d, len(rs), hits / n, sum(r.token_f1 for r in rs) / n, wall[m, d] / n, cpu[m, d] / n,
                     wall[m, d] / hits if hits else float("inf"),
                     sum(r.foresight.usage.llm_calls + r.update.usage.llm_calls for r in rs) / n,
                     sum(r.foresight.usage.prompt_tokens for r in rs) / n,
                     sum(r.foresight.usage.completion_tokens for r in rs) / n,
                     reused / prompt if prompt else float("nan"),
                     stats.accepted / stats.drafted if stats and stats.drafted else float("nan"),
                     sum(1 for r in rs if r.foresight.usage.llm_calls == 0) / n])
    print(f"{args.env}: first {len(steps)} transitions of {data}, {args.model}, preset {args.preset}, interleaved, "
          f"load average at end {os.getloadavg()}")
    print(table(["method", "decoder", "n", "EM", "token F1", "wall s/tr", "CPU s/tr", "s per EM", "LLM calls/tr",
                 "prompt tok/tr", "compl. tok/tr", "reused prompt share", "accepted draft share",
                 "no-LLM share"], rows))
    pairs = [("default", "lookup"), ("plain", "lookup"), ("plain", "lookup-d6"), ("lookup-d6", "lookup"),
             ("plain-noflash", "plain")]
    for ref, other in pairs:
        if ref not in decoders or other not in decoders:
            continue
        same = []
        for m in methods:
            a, b = records[m, ref], records[m, other]
            identical = sum(x.foresight.prediction == y.foresight.prediction for x, y in zip(a, b, strict=True))
            diffs = [abs(x.foresight.mean_logprob - y.foresight.mean_logprob) for x, y in zip(a, b, strict=True)
                     if x.foresight.mean_logprob is not None and y.foresight.mean_logprob is not None]
            same.append([m, _ratio(wall[m, ref], wall[m, other]), f"{identical}/{len(a)}", max(diffs, default=0.0)])
        print(table(["method", f"speed-up {ref}/{other}", "identical predictions", "max |Δ mean log-prob|"], same))
    ratios = [[m, d, _ratio(wall[m, d], wall["zero-shot", d]), _ratio(cpu[m, d], cpu["zero-shot", d])]
              for m, d in cells if m not in ("zero-shot", "retrieval-copy") and ("zero-shot", d) in wall]
    if ratios:
        print(table(["method", "decoder", "wall / zero-shot", "CPU / zero-shot"], ratios))
    for d in decoders:
        base = wall.get(("zero-shot", d)) or float("nan")
        print(f"{d}: ratio_worldevolver_vs_zero_shot={_ratio(wall.get(('worldevolver', d), float('nan')), base):.3f} "
              f"ratio_memo_vs_zero_shot={_ratio(wall.get(('worldevolver-memo', d), float('nan')), base):.3f}")


if __name__ == "__main__":
    main()
