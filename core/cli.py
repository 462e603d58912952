"""The ``worldevolver`` console script: one argparse entry point with subcommands.

Subcommands live in the modules that own them; each module exposes ``register(subparsers)``
and is listed in :data:`SUBCOMMAND_MODULES`.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from worldevolver import __version__
from worldevolver.evals import cli_analysis, cli_build, cli_plan, cli_predict
from worldevolver.lm.errors import CorruptCacheError, ProviderError
from worldevolver.options import add_lm_options, lm_from_args

# Modules that add subcommands, in the order of the help listing.
SUBCOMMAND_MODULES = (cli_build, cli_predict, cli_analysis, cli_plan)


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
          f"prompt_tokens={result.usage.prompt_tokens} completion_tokens={result.usage.completion_tokens} "
          f"seconds={result.usage.latency_s:.2f}", file=sys.stderr)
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

    for module in SUBCOMMAND_MODULES:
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
    except (FileNotFoundError, KeyError, ValueError, CorruptCacheError, ProviderError) as exc:
        # bad input, a damaged store or a provider that cannot answer: a clear message, not a traceback
        if os.environ.get("WORLDEVOLVER_DEBUG") == "1":
            raise
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
