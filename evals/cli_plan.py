"""``worldevolver plan``: the planning evaluation from the command line.

Sampling is fixed by the protocol (trial i: seed 42 + i; temperature 0 on trial 0, then
``--retry-temperature``), so the shared ``--temperature`` / ``--seed`` options are not used
here; ``--top-p`` and ``--max-tokens`` (the agent's completion budget) are.
"""

from __future__ import annotations

import argparse
import json
import sys


def config_from_args(args: argparse.Namespace):
    """A :class:`~worldevolver.evals.plan.PlanConfig` from parsed options."""
    from worldevolver.evals.plan import PlanConfig

    out = args.out or f"runs/plan/{args.env}-{args.agent}-{args.world_model}" + (
        "-noft" if args.foresight == "always" else "")
    return PlanConfig(env=args.env, agent=args.agent, world_model=args.world_model, model=args.model,
                      api_base=args.api_base, preset=args.preset, layout=args.layout, tasks=args.tasks,
                      task_ids=args.task_id or None, trials=args.trials, max_steps=args.max_steps, reset=args.reset,
                      tau=args.tau, tau_file=args.tau_file, foresight=args.foresight, expert_p=args.expert_p,
                      corruption_rate=args.corruption_rate, retry_temperature=args.retry_temperature,
                      top_p=args.top_p, agent_max_tokens=args.max_tokens, simplifications=args.simplifications,
                      alfworld_expert=args.alfworld_expert, rawm_data=args.rawm_data,
                      out=out, cache_mode=args.cache_mode, cache_dir=args.cache_dir, progress=not args.no_progress)


def _cmd_plan(args: argparse.Namespace) -> int:
    from worldevolver.evals.plan import PlanRun

    config = config_from_args(args)
    summary = PlanRun(config).run()
    keys = ("n_tasks", "n_trials", "success_rate", "success_rate_ci95", "success_at_1", "progress_rate",
            "best_of_l_curve", "grounding", "action_change_rate", "overhead", "tau")
    print(json.dumps({k: summary.get(k) for k in keys} | {"out": config.out}, indent=2))
    return 0


def add_plan_options(parser: argparse.ArgumentParser) -> None:
    """The options of ``plan``."""
    from worldevolver.cli import add_lm_options

    parser.add_argument("--env", required=True, choices=("alfworld", "scienceworld"))
    parser.add_argument("--agent", default="react", choices=("react", "reflact", "expert"))
    parser.add_argument("--world-model", default="none",
                        help="none, or a registered world model (worldevolver, zero-shot, itp-i, oracle, ...)")
    parser.add_argument("--tasks", type=int, default=None, help="first N tasks of the planning set")
    parser.add_argument("--task-id", action="append", default=[], help="run only these task ids (repeatable)")
    parser.add_argument("--trials", type=int, default=5, help="L trials per task (paper: 5)")
    parser.add_argument("--max-steps", type=int, default=30, help="agent steps per trial (paper: 30)")
    parser.add_argument("--reset", choices=("none", "task"), default="none",
                        help="task: clear the world model's memories before each task")
    tau = parser.add_mutually_exclusive_group()
    tau.add_argument("--tau", type=float, default=None, help="selective-foresight threshold")
    tau.add_argument("--tau-file", default=None, help="JSON of τ keyed 'env|agent|model'")
    parser.add_argument("--foresight", choices=("gated", "always"), default="gated",
                        help="always: show every prediction (WorldEvolver w/o F_t)")
    parser.add_argument("--expert-p", type=float, default=0.0, help="expert agent: random-action probability")
    parser.add_argument("--corruption-rate", type=float, default=0.3, help="noisy-oracle corruption rate")
    parser.add_argument("--retry-temperature", type=float, default=0.7, help="temperature of trials >= 2")
    parser.add_argument("--preset", choices=("fast", "paper"), default="fast")
    parser.add_argument("--layout", choices=("paper", "completion"), default=None,
                        help="override the preset's prompt layout (agent and world model)")
    parser.add_argument("--simplifications", default="agentboard",
                        help="ScienceWorld simplifications (agentboard: the AgentBoard set; '' for none)")
    parser.add_argument("--rawm-data", default=None,
                        help="rawm-phi: Word2World file whose transitions form its fixed retrieval library")
    parser.add_argument("--alfworld-expert", choices=("walkthrough", "planner"), default=None,
                        help="ALFWorld expert: the stored walkthrough, or the planner re-planning every step "
                             "(default: planner for --agent expert, else walkthrough)")
    parser.add_argument("--out", default=None, help="run folder (default runs/plan/<env>-<agent>-<world model>)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_lm_options(parser)


def register(subparsers) -> None:
    """Add ``plan`` to the main CLI."""
    parser = subparsers.add_parser("plan", help="agent planning evaluation with world-model foresight (Table 3)")
    add_plan_options(parser)
    parser.set_defaults(func=_cmd_plan, max_tokens=128)


def main(argv: list[str] | None = None) -> int:
    """Run ``plan`` standalone (until the lead wires it into the main CLI)."""
    parser = argparse.ArgumentParser(prog="worldevolver")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(["plan", *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
