"""ScienceWorld: 30 science-school task types, through the ``scienceworld`` package (a JVM).

One folder of truth: the simulator adapter (:mod:`.env`), transition-set building
(:mod:`.building`), the agent prompts (:mod:`.prompts`) and the planning task set
(:mod:`.tasks`), described to the runners by :data:`SPEC`. Importing it starts no JVM (the
``scienceworld`` package is imported when a simulator is built).
"""

from __future__ import annotations

from typing import Any

from worldevolver.evals.envs.scienceworld import building
from worldevolver.evals.envs.scienceworld.env import SPLITS, ScienceWorldTextEnv
from worldevolver.evals.envs.scienceworld.prompts import AGENT_PROMPTS
from worldevolver.evals.envs.spec import EnvOptions, EnvSpec
from worldevolver.memory.factorizers import Factorizer

BUILDER_STEP_LIMIT = 2000  # gold paths reach 763 steps (plus off-plan insertions)


def planning_kwargs(options: EnvOptions, expert_agent: bool) -> dict[str, Any]:
    """The simplifications of a planning run (``agentboard`` by default)."""
    return {"simplifications": options.simplifications}


def factorizer() -> Factorizer:
    """ScienceWorld's deterministic template parser (imported on first use)."""
    from worldevolver.memory.parsers.scienceworld import ScienceWorldParser

    return ScienceWorldParser()


SPEC = EnvSpec(
    key="scienceworld",
    display_name="ScienceWorld",
    make=ScienceWorldTextEnv,
    planning_kwargs=planning_kwargs,
    factorizer=factorizer,
    agent_prompts=AGENT_PROMPTS,
    demos_file="agent_demos_scienceworld.json",
    look_action="look around",
    strict_admissible=False,
    default_split="dev",
    splits=SPLITS,
    taskset="scienceworld_test90",
    progress_definition="ScienceWorld score/100, max over steps and trials",
    select_tasks=building.select_tasks,
    play_episode=building.play_episode,
    builder_kwargs={"step_limit": BUILDER_STEP_LIMIT},
    shipped_sets={"scienceworld-small": "scienceworld_dev_small.json",
                  "scienceworld-test-long": "scienceworld_test_long.json"},
    paper_tau={"gemma": {"react": 1 - 1e-4, "reflact": 1 - 1e-4}, "gpt": {"react": 1 - 1e-4, "reflact": 1 - 1e-3}},
    fast_preset={"card_state_words": 6, "memo_min_agree": 1},
)
