"""Re-record the prompt snapshots of compiled (demo-carrying) programs: ``tests/fixtures/dspy_demos/prompts.json``.

Each case renders one signature through one adapter with two demos; ``tests/test_adapters_demos.py``
renders the same cases and compares them with the file. Run after an intended prompt change:

    python scripts/record_demo_snapshots.py
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import dspy

from worldevolver.signatures.adapters import CompletionAdapter, PaperTemplateAdapter
from worldevolver.signatures.agents import AgentCompletionAdapter, AgentPaperAdapter, agent_signature
from worldevolver.signatures.world_model import WorldEvolverWorldModel, ZeroShotWorldModel

OUT = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "dspy_demos" / "prompts.json"

DEMOS = [
    dspy.Example(task_goal="put a mug in cabinet.",
                 observation="You arrive at sinkbasin 1. On the sinkbasin 1, you see a mug 2.",
                 action="take mug 2 from sinkbasin 1", next_observation="You pick up the mug 2 from the sinkbasin 1."),
    dspy.Example(task_goal="heat some egg and put it in garbagecan.", observation="You arrive at microwave 1. The "
                 "microwave 1 is closed.", action="open microwave 1",
                 next_observation="You open the microwave 1. The microwave 1 is open. In it, you see nothing."),
]
QUERY = {"env_name": "ALFWorld", "task_goal": "put a clean mug in coffeemachine.", "history": "",
         "observation": "You arrive at fridge 1. The fridge 1 is closed.", "action": "open fridge 1",
         "rules": "## Frame Axioms and Persistence Rules\n- open.no_effect: opening never moves objects",
         "retrieved": ""}
AGENT_DEMOS = [dspy.Example(goal="put some alarmclock on desk.", trajectory="Observation: You are in a room.",
                            action="go to sidetable 1")]
AGENT_QUERY = {"examples": "Your task is to: put a pen on desk.\nObservation: ...\nAction: go to desk 1",
               "goal": "put a book on bed.", "trajectory": "Observation: You are in the middle of a room."}


def render_cases() -> dict[str, Any]:
    """Every snapshot case: adapter messages with demos."""
    agent = agent_signature("react", "Interact with a household to solve a task.")
    we_inputs = {k: v for k, v in QUERY.items() if k in WorldEvolverWorldModel.input_fields}
    zs_inputs = {k: v for k, v in QUERY.items() if k in ZeroShotWorldModel.input_fields}
    return {
        "completion_worldevolver": CompletionAdapter().format(WorldEvolverWorldModel, DEMOS, we_inputs),
        "paper_worldevolver": PaperTemplateAdapter().format(WorldEvolverWorldModel, DEMOS, we_inputs),
        "paper_zero_shot": PaperTemplateAdapter().format(ZeroShotWorldModel, DEMOS, zs_inputs),
        "agent_paper": AgentPaperAdapter().format(agent, AGENT_DEMOS, AGENT_QUERY),
        "agent_completion": AgentCompletionAdapter().format(agent, AGENT_DEMOS, AGENT_QUERY),
    }


if __name__ == "__main__":
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(render_cases(), indent=2) + "\n")
    print(f"wrote {OUT}")
