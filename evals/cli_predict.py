"""``worldevolver predict``: the prediction evaluation from the command line."""

from __future__ import annotations

import argparse
import json
import sys


def add_predict_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``predict`` and the sweep."""
    from worldevolver.cli import add_lm_options

    parser.add_argument("--data", required=True,
                        help="a Word2World JSON file, or a shipped set: alfworld-small, scienceworld-small")
    parser.add_argument("--env", required=True, choices=("alfworld", "scienceworld"))
    parser.add_argument("--preset", choices=("fast", "paper"), default="fast",
                        help="fast: deterministic g and critic, completion layout on local models; "
                             "paper: the paper's layout, LLM factorizer and critic")
    parser.add_argument("--layout", choices=("paper", "completion", "chat", "json"), default=None,
                        help="override the preset's prompt layout")
    parser.add_argument("--k-episodic", type=int, default=5, help="k_ME, retrieved transitions (paper: 5)")
    parser.add_argument("--k-semantic", type=int, default=1, help="k_MS, mismatches per critic batch (paper: 1)")
    parser.add_argument("--tau", type=float, default=None, help="selective-foresight threshold (recorded only)")
    parser.add_argument("--history-turns", type=int, default=0, help="h, past turns shown (paper: 0)")
    parser.add_argument("--card-state-words", type=int, default=None,
                        help="words kept of each retrieved card's state (default: fast 12, paper whole)")
    parser.add_argument("--order-seed", type=int, default=None, help="shuffle trajectories with this seed")
    parser.add_argument("--reset", choices=("none", "trajectory"), default="none",
                        help="trajectory: clear memories before each trajectory (the reset control)")
    parser.add_argument("--limit", type=int, default=None, help="evaluate at most N transitions")
    parser.add_argument("--memory", default=None, help="folder with episodic.json / semantic.json to start from")
    parser.add_argument("--embedder", default="minilm",
                        help="cosine metric and RAWM-phi embeddings: minilm (offline), none, or a litellm model")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_lm_options(parser)


def config_from_args(args: argparse.Namespace, method: str, out: str):
    from worldevolver.evals.predict import PredictConfig

    return PredictConfig(data=args.data, env=args.env, method=method, model=args.model, api_base=args.api_base,
                         preset=args.preset, layout=args.layout, k_episodic=args.k_episodic,
                         k_semantic=args.k_semantic, tau=args.tau, history_turns=args.history_turns,
                         order_seed=args.order_seed, reset=args.reset, limit=args.limit,
                         max_tokens=args.max_tokens, card_state_words=args.card_state_words,
                         out=out, memory=args.memory, cache_mode=args.cache_mode, cache_dir=args.cache_dir,
                         embedder=args.embedder, progress=not args.no_progress)


def _cmd_predict(args: argparse.Namespace) -> int:
    from worldevolver.evals.predict import PredictRun

    out = args.out or f"runs/predict/{args.env}-{args.method}"
    summary = PredictRun(config_from_args(args, args.method, out)).run()
    keys = ("n", "exact_match", "token_f1_mean", "token_f1_micro", "cosine_similarity")
    print(json.dumps({k: summary.get(k) for k in keys} | {"cost": summary["cost"], "out": out}, indent=2))
    return 0


def register(subparsers) -> None:
    """Add ``predict`` to the main CLI."""
    parser = subparsers.add_parser("predict", help="next-observation prediction evaluation (Table 2 protocol)")
    parser.add_argument("--method", default="worldevolver", help="a registered world model (see --list-methods)")
    parser.add_argument("--out", default=None, help="run folder (default runs/predict/<env>-<method>)")
    add_predict_options(parser)
    parser.set_defaults(func=_cmd_predict, max_tokens=160)


if __name__ == "__main__":
    from worldevolver.cli import main

    sys.exit(main(["predict", *sys.argv[1:]]))
