"""Fidelity to the paper's appendix: each rendered template holds the figure's fixed sentences and block headers.

The snapshots (``test_prompt_snapshots.py``) guard drift; these tests guard fidelity: every string
below is quoted from the paper's LaTeX (appendix prompt figures), with ``{env_name}`` filled in as
ALFWorld / ScienceWorld, LaTeX quotes and escapes written as plain text.
"""

from __future__ import annotations

import pytest

from worldevolver.evals.envs.registry import get_spec
from worldevolver.memory.episodic import render_cards
from worldevolver.memory.semantic import Mismatch, RuleProposal, SemanticMemory
from worldevolver.programs.agents import AgentView, ReActAgent, ReflActAgent, Turn
from worldevolver.signatures.adapters import PaperTemplateAdapter
from worldevolver.signatures.memory_ops import ExtractPreservationRules, FactorizeObservation, render_mismatch_batch
from worldevolver.signatures.world_model import WORLD_MODEL_SIGNATURES

BASE = ("You are a world model for the ALFWorld environment. Given the agent's current observation, its proposed "
        "action, and the task goal, predict what the agent will observe next.")
OUTPUT_FORMAT = ('Output format: a single paragraph starting with "Prediction:" describing the next observation in '
                 "the style of the environment's own text output.")
EPISODIC = ('If a "## Retrieved similar past transitions" section is provided, use those transitions as analogies '
            "for what can change after this action. Let the retrieved transitions guide what changes, but keep the "
            "prediction consistent with the current observation and task goal.")
SEMANTIC = ('If a "## Frame Axioms and Persistence Rules" section appears above, treat each rule as a constraint: do '
            "not predict any change to a property the rules say does not change for the action being taken. Use the "
            "rules to filter out spurious changes.")
WE_SEMANTIC = ('If a "## Frame Axioms and Persistence Rules" section appears above, treat each rule as a constraint: '
               "do not predict any change to a property the rules say does not change for the action being taken.")
WE_EPISODIC = ('If a "## Retrieved similar past transitions" section is provided, use those transitions as analogies '
               "for what can change after this action. Let the retrieved transitions guide what changes, and use the "
               "frame axioms / persistence rules to filter out spurious changes.")
RAWM = ("You are a world model. Given the agent's current state and proposed action, predict what the agent will "
        "observe next.")
ITP = ("You are a world model for the ALFWorld environment. Given an action/observation history, imagine the next "
       "few steps, describing likely observations and key objects.")
RULES_HEADER, CARDS_HEADER = "## Frame Axioms and Persistence Rules", "## Retrieved similar past transitions"
WM_USER = ("Task goal: ", "Current observation: ", "Proposed action: ")

# template -> (sentences in the system message, whether "Output format" is shown, user labels in order)
WORLD_MODELS = {
    "zero-shot": ([BASE], True, WM_USER),
    "rawm-phi": ([RAWM, CARDS_HEADER, "Transition 1:", "State:", "Action:", "Observation:"], True,
                 ("Current state: ", "Proposed action: ")),
    "itp-i": ([ITP], False, ("Goal: ", "Current state: ", "Action: ")),
    "episodic": ([BASE, EPISODIC, CARDS_HEADER, "Transition 1:"], True, WM_USER),
    "semantic": ([BASE, SEMANTIC, RULES_HEADER, "Rule 1:"], True, WM_USER),
    "worldevolver": ([BASE, WE_SEMANTIC, WE_EPISODIC, RULES_HEADER, CARDS_HEADER], True, WM_USER),
}
INPUTS = {"env_name": "ALFWorld", "task_goal": "put a cool apple in countertop.", "history": "",
          "observation": "You arrive at fridge 2. The fridge 2 is closed.", "action": "open fridge 2"}


def rules_block() -> str:
    memory = SemanticMemory(critic=lambda env, batch: [RuleProposal(key="examine.location",
                                                                    text="Examining an object does not move it.")])
    memory.add_mismatch(Mismatch(state="s", action="examine apple 1", prediction="p", gold_next="g"))
    return memory.render().text


CARDS = render_cards([("You arrive at fridge 1.", "open fridge 1", "You open the fridge 1.")])


@pytest.mark.parametrize("method", sorted(WORLD_MODELS))
def test_world_model_template_matches_the_appendix(method):
    sentences, shows_format, labels = WORLD_MODELS[method]
    signature = WORLD_MODEL_SIGNATURES[method]
    inputs = {**INPUTS, "rules": rules_block(), "retrieved": CARDS}
    system, user = PaperTemplateAdapter().format(signature, [], {k: v for k, v in inputs.items()
                                                                 if k in signature.input_fields})
    assert system["role"] == "system" and user["role"] == "user"
    for sentence in sentences:
        assert sentence in system["content"], (method, sentence)
    assert (OUTPUT_FORMAT in system["content"]) is shows_format
    positions = [user["content"].find(label) for label in labels]
    assert -1 not in positions and positions == sorted(positions), (method, user["content"])
    if RULES_HEADER in system["content"] or CARDS_HEADER in system["content"]:  # grounding blocks above the text
        first_block = min(system["content"].find(h) for h in (RULES_HEADER, CARDS_HEADER) if h in system["content"])
        assert first_block < system["content"].find(sentences[0])  # sentences[0]: the instruction
    if method == "worldevolver":  # "Semantic above, Episodic below"
        assert system["content"].find(RULES_HEADER) < system["content"].find(CARDS_HEADER)
    if method == "semantic":
        assert "Rule 1: Examining an object does not move it. (evidence 1.00)" in system["content"]


def test_factorizer_template_matches_the_appendix():
    system, user = PaperTemplateAdapter().format(FactorizeObservation, [], {"env": "ALFWorld",
                                                                            "observation": "The fridge 1 is open."})
    assert system["content"] == ("You extract compact world-state triples from text observations. Return only valid "
                                 "JSON; do not explain.")
    for line in ("Extract (subject, predicate, object) triples that describe the world state from the observation "
                 "below. Output ONLY a JSON array of triples, each triple as a 3-element array of strings.",
                 "Environment: ALFWorld", "Observation: The fridge 1 is open.",
                 "Respond with JSON array only, no other text. Example output format:",
                 '[["fridge 1", "is", "open"], ["mug 1", "on", "countertop 2"], ["water 1", "state", "liquid"]]'):
        assert line in user["content"], line


def test_rule_extractor_template_matches_the_appendix():
    batch = render_mismatch_batch([("You arrive at fridge 1.", "examine fridge 1", "The apple 1 is gone.",
                                    "The fridge 1 is closed.")])
    system, user = PaperTemplateAdapter().format(ExtractPreservationRules, [], {"env": "ALFWorld",
                                                                                "mismatches": batch})
    for line in ("You are extracting PRESERVATION RULES for the ALFWorld text environment from world model "
                 "prediction mismatches.",
                 "A preservation rule says what should stay the same after an action. Look for cases where the "
                 "prediction changed a fact, but the gold next observation shows that the fact did not change.",
                 "Return one JSON object per general rule:",
                 'Only output rules about facts that should NOT have changed. If the batch does not show a reusable '
                 "preservation rule, output []. Do not invent rules to fill the list.",
                 "Output strict JSON only: a single list of objects with key and text fields. No markdown fences and "
                 "no commentary."):
        assert line in system["content"], line
    for line in ("Environment: ALFWorld", "From the following mismatches, extract preservation rules (what does NOT "
                 "change after the action). Return strict JSON only: a JSON list of objects.", "Mismatch 1:",
                 "State: You arrive at fridge 1.", "Action: examine fridge 1", "Prediction: The apple 1 is gone.",
                 "Gold next observation: The fridge 1 is closed."):
        assert line in user["content"], line


AGENTS = {  # (env, agent class) -> sentences quoted from the agent figures
    ("alfworld", ReActAgent): ["Your task is to interact with a virtual household simulator to accomplish a specific "
                               "task. With each interaction, you will receive an observation.",
                               "For each of your turns, you will be given the observation of the last turn. You "
                               "should first think about what to do, and then output the action for this turn.",
                               "Thought:", "Action:"],
    ("alfworld", ReflActAgent): ["For each of your turns, you should first reflect in one sentence on the agent's "
                                 "state in relation to the task goal, and then output the action for this turn.",
                                 "Reflection:", "Action:"],
    ("scienceworld", ReActAgent): ["You are an agent in a virtual science school environment, tasked to interact "
                                   "with various elements.", "look around", "focus on", "Thought:", "Action:"],
    ("scienceworld", ReflActAgent): ["You are an agent in a virtual science school environment, tasked to interact "
                                     "with various elements.", "For each of your turns, you should first reflect in "
                                     "one sentence on the agent's state in relation to the task goal",
                                     "Reflection:"],
}


@pytest.mark.parametrize(("env", "cls"), list(AGENTS), ids=lambda v: getattr(v, "__name__", v))
def test_agent_template_matches_the_appendix(env, cls):
    spec = get_spec(env)
    agent = cls(None, instructions=spec.agent_prompts[cls.style], demos=[], layout="paper")
    view = AgentView(env=env, goal="put a mug in sink.", initial_observation="You are in a room.",
                     turns=[Turn(action="look", observation="You see a sink.")])
    messages = agent.adapter.format(agent.signature, [], agent.inputs(view, None))
    text = "\n".join(m["content"] for m in messages)
    for sentence in AGENTS[(env, cls)]:
        assert sentence in text, (env, cls.__name__, sentence)
    assert "put a mug in sink." in text and "You see a sink." in text
