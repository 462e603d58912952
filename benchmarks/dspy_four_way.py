"""The four-way comparison: frozen, offline-compiled, online-evolving, and compiled-then-evolving world models.

For each environment the shipped transition set is split by trajectory: the first ``--train``
trajectories are the optimizers' training set, the next ``--dev`` their validation set, and the
remaining trajectories are held apart for evaluation (the first ``--n`` of their transitions, in
file order). Arms, all on the same backbone and the same held-apart transitions:

1. ``zero-shot``: the frozen prompt;
2. ``zero-shot + labeled`` / ``+ bootstrap-rs``: the prompt compiled offline (demo selection:
   ``dspy.LabeledFewShot``, ``dspy.BootstrapFewShotWithRandomSearch``);
3. ``worldevolver``: online self-evolution from empty memory;
4. ``worldevolver + labeled``: the prompt compiled offline (on empty memory), then the memory
   evolves online.

Every step is a CLI call (``worldevolver optimize`` then ``worldevolver predict --program``) into
``--out``; LLM calls are recorded there (``llm/``), runs resume, compiles are skipped when done.

    python benchmarks/dspy_four_way.py --envs alfworld,scienceworld --n 40 --out runs/four-way
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from worldevolver.cli import main
from worldevolver.evals.envs.registry import resolve_shipped_set

SETS = {"alfworld": "alfworld-small", "scienceworld": "scienceworld-small", "textworld": "textworld-small"}
ARMS = (  # name, method, optimizer or None
    ("zero-shot", "zero-shot", None),
    ("zero-shot + labeled", "zero-shot", "labeled"),
    ("zero-shot + bootstrap-rs", "zero-shot", "bootstrap-rs"),
    ("worldevolver (online)", "worldevolver", None),
    ("worldevolver + labeled (then online)", "worldevolver", "labeled"),
)


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name).strip("-").replace("--", "-")


def run_env(env: str, args: argparse.Namespace, out: Path) -> list[dict]:
    shipped = SETS[env]
    records = json.loads(Path(resolve_shipped_set(shipped)).read_text())
    held = out / "heldout.json"
    held.write_text(json.dumps(records[args.train + args.dev:]))
    common = ["--env", env, "--model", args.model, "--cache-mode", "record", "--cache-dir", str(out / "llm")]
    rows = []
    for name, method, optimizer in ARMS:
        if optimizer == "bootstrap-rs" and args.skip_bootstrap:
            continue
        extra: list[str] = []
        compile_s = 0.0
        if optimizer:
            state = out / f"{slug(name)}.json"
            start = time.perf_counter()
            dev = f"{shipped}[{args.train}:{args.train + args.dev}]"
            code = main(["optimize", *common, "--method", method, "--optimizer", optimizer,
                         "--train", f"{shipped}[:{args.train}]", "--dev", dev, "--limit-dev", str(args.limit_dev),
                         "--max-demos", str(args.demos), "--candidates", str(args.candidates),
                         "--threshold", str(args.threshold), "--out", str(state), "--no-progress"])
            compile_s = time.perf_counter() - start
            if code:
                raise SystemExit(f"optimize {name} on {env} failed ({code})")
            extra = ["--program", str(state)]
        run = out / slug(name)
        code = main(["predict", *common, "--data", str(held), "--method", method, "--limit", str(args.n),
                     "--out", str(run), "--embedder", "none", "--no-progress", "--allow-failures", *extra])
        if code:
            raise SystemExit(f"predict {name} on {env} failed ({code})")
        summary = json.loads((run / "summary.json").read_text())
        cost = summary["cost"]
        rows.append({"env": env, "arm": name, "n": summary["n"], "exact_match": summary["exact_match"],
                     "token_f1": summary["token_f1_mean"], "prompt_tokens": cost["prompt_tokens_per_transition"],
                     "seconds": cost["seconds_per_transition"], "compile_s": compile_s})
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| env | arm | n | EM % | F1 % | prompt tok/tr | s/transition | compile s |", "|" + "---|" * 8]
    for r in rows:
        lines.append(f"| {r['env']} | {r['arm']} | {r['n']} | {100 * r['exact_match']:.1f} | {100 * r['token_f1']:.1f} "
                     f"| {r['prompt_tokens']:.0f} | {r['seconds']:.2f} | {r['compile_s']:.0f} |")
    return "\n".join(lines)


def main_cli() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default="alfworld,scienceworld")
    parser.add_argument("--model", default="local/gemma-3-270m")
    parser.add_argument("--n", type=int, default=40, help="held-apart transitions evaluated per env")
    parser.add_argument("--train", type=int, default=20, help="training trajectories")
    parser.add_argument("--dev", type=int, default=5, help="validation trajectories")
    parser.add_argument("--limit-dev", type=int, default=10, help="validation transitions used")
    parser.add_argument("--demos", type=int, default=4)
    parser.add_argument("--candidates", type=int, default=1, help="bootstrap-rs random candidates")
    parser.add_argument("--threshold", type=float, default=0.5, help="bootstrap: F1 a demo must reach")
    parser.add_argument("--skip-bootstrap", action="store_true")
    parser.add_argument("--out", default="runs/four-way")
    args = parser.parse_args()
    rows = []
    for env in args.envs.split(","):
        out = Path(args.out) / env
        out.mkdir(parents=True, exist_ok=True)
        print(f"# {env} (load average {os.getloadavg()})", flush=True)
        rows += run_env(env, args, out)
        (Path(args.out) / "rows.json").write_text(json.dumps(rows, indent=2))
    print(f"load average at the end {os.getloadavg()}")
    print(table(rows))


if __name__ == "__main__":
    main_cli()
