"""ALFWorld: household tasks on TextWorld's PDDL engine and the real game files.

One folder of truth: the simulator adapter (:mod:`.env`), where the games come from
(:mod:`.data`), task progress (:mod:`.progress`), command normalisation (:mod:`.commands`),
transition-set building (:mod:`.building`), the agent prompts (:mod:`.prompts`) and the
planning task set (:mod:`.tasks`), described to the runners by :data:`SPEC`. Importing it
loads no simulator (TextWorld and ALFWorld are imported when a game is opened).
"""

from __future__ import annotations

from typing import Any

from worldevolver.evals.envs.alfworld import building
from worldevolver.evals.envs.alfworld.commands import to_engine_command
from worldevolver.evals.envs.alfworld.data import SPLITS
from worldevolver.evals.envs.alfworld.env import AlfWorldEnv
from worldevolver.evals.envs.alfworld.prompts import AGENT_PROMPTS
from worldevolver.evals.envs.spec import EnvOptions, EnvSpec
from worldevolver.memory.factorizers import Factorizer


def planning_kwargs(options: EnvOptions, expert_agent: bool) -> dict[str, Any]:
    """The expert of a planning run: ``options.alfworld_expert``, else the PDDL planner for the
    expert agent (it recovers from detours), else the stored walkthrough."""
    return {"expert": options.alfworld_expert or ("planner" if expert_agent else "walkthrough")}


def factorizer() -> Factorizer:
    """ALFWorld's deterministic template parser (imported on first use)."""
    from worldevolver.memory.parsers.alfworld import ALFWorldParser

    return ALFWorldParser()


SPEC = EnvSpec(
    key="alfworld",
    display_name="ALFWorld",
    make=AlfWorldEnv,
    planning_kwargs=planning_kwargs,
    factorizer=factorizer,
    agent_prompts=AGENT_PROMPTS,
    demos_file="agent_demos_alfworld.json",
    default_split="valid_seen",
    splits=SPLITS,
    taskset="alfworld_valid_unseen",
    progress_definition=("ALFWorld best fraction of the goal's PDDL conditions satisfied (1.0 on a win; "
                         "evals/envs/alfworld/progress.py), max over steps and trials"),
    select_tasks=building.select_tasks,
    play_episode=building.play_episode,
    shipped_sets={"alfworld-small": "alfworld_valid_seen_small.json",
                  "alfworld-unseen-long": "alfworld_valid_unseen_long.json"},
    canonical_action=to_engine_command,
    paper_tau={"gemma": {"react": 1 - 1e-4, "reflact": 1 - 1e-5}, "gpt": {"react": 1 - 1e-6, "reflact": 1 - 1e-6}},
    fast_preset={"rules_order": "stable", "k_episodic": 1, "card_state_words": 6, "memo_min_agree": 1},
)
