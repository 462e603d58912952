"""The ``worldevolver`` console script: one argparse entry point with subcommands.

Subcommands live in the modules that own them; each module exposes
``register(subparsers)`` and is listed in :data:`SUBCOMMAND_MODULES`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from worldevolver import __version__

# Modules that add subcommands; a module that is not importable is skipped with a note.
SUBCOMMAND_MODULES = (
    "worldevolver.evals.cli_build",
    "worldevolver.evals.cli_predict",
    "worldevolver.evals.cli_analysis",
    "worldevolver.evals.cli_plan",
)


def add_lm_options(parser: argparse.ArgumentParser, *, default_model: str | None = None) -> None:
    """The backbone and record/replay options every LLM-calling subcommand takes."""
    from worldevolver.lm.factory import DEFAULT_CACHE_DIR, DEFAULT_MODEL
    from worldevolver.lm.replay import CACHE_MODES

    parser.add_argument("--model", default=default_model or DEFAULT_MODEL,
                        help="litellm model string: local/gemma-3-270m (embedded), openai/..., hosted_vllm/...")
    parser.add_argument("--api-base", default=None, help="endpoint for self-hosted servers (hosted_vllm/)")
    parser.add_argument("--temperature", type=float, default=0.0, help="sampling temperature (paper: 0)")
    parser.add_argument("--top-p", type=float, default=0.5, help="nucleus mass (paper: 0.5)")
    parser.add_argument("--seed", type=int, default=42, help="sampling seed (paper: 42)")
    parser.add_argument("--max-tokens", type=int, default=256, help="completion budget per call")
    parser.add_argument("--cache-mode", choices=CACHE_MODES, default="live",
                        help="live: call the model; record: call and store; replay: serve only from the store")
    parser.add_argument("--cache-dir", default=str(DEFAULT_CACHE_DIR), help="record/replay store directory")


def lm_from_args(args: argparse.Namespace):
    """Configure record/replay and build the ``dspy.LM`` the options describe."""
    from worldevolver.lm.factory import configure_cache, make_lm

    configure_cache(args.cache_mode, args.cache_dir)
    return make_lm(args.model, api_base=args.api_base, temperature=args.temperature, top_p=args.top_p,
                   seed=args.seed, max_tokens=args.max_tokens)


def _cmd_doctor(args: argparse.Namespace) -> int:
    from worldevolver.doctor import run_doctor

    return run_doctor()


def _cmd_ask(args: argparse.Namespace) -> int:
    from worldevolver.lm.calls import complete

    lm = lm_from_args(args)
    completion_form = args.form == "completion" or (args.form == "auto" and args.model.startswith("local/"))
    stop = args.stop or (["\n\n"] if completion_form else None)
    result = complete(lm, args.prompt, completion_form=completion_form, stop=stop)
    conf = result.confidence
    print(result.text.strip())
    q = "unavailable" if conf.q is None else f"{conf.q:.6f}"
    print(f"confidence q={q} (source={conf.source}, tokens={conf.n_tokens}, "
          f"mean_logprob={conf.mean_logprob if conf.mean_logprob is None else round(conf.mean_logprob, 6)}) "
          f"prompt_tokens={result.prompt_tokens} completion_tokens={result.completion_tokens} "
          f"seconds={result.seconds:.2f}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="worldevolver",
        description="Self-evolving world models for LLM agents: prediction and planning evaluations.",
    )
    parser.add_argument("--version", action="version", version=f"worldevolver {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    doctor = sub.add_parser("doctor", help="check Java, simulators, game data, the local model, litellm")
    doctor.set_defaults(func=_cmd_doctor)

    ask = sub.add_parser("ask", help="one completion with its confidence")
    ask.add_argument("prompt", help="the prompt text")
    ask.add_argument("--form", choices=("auto", "chat", "completion"), default="auto",
                     help="completion: continue the raw prompt (default for local base models)")
    ask.add_argument("--stop", action="append", default=None, help="stop string (repeatable)")
    add_lm_options(ask)
    ask.set_defaults(func=_cmd_ask)

    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ImportError as exc:
            print(f"note: subcommands of {name} unavailable: {exc}", file=sys.stderr)
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``worldevolver`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (FileNotFoundError, KeyError, ValueError) as exc:  # bad input: a clear message, not a traceback
        if os.environ.get("WORLDEVOLVER_DEBUG") == "1":
            raise
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
