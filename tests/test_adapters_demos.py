"""Demos in every prompt layout: snapshots of compiled prompts, no demos = the uncompiled prompt, DSPy's adapters."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import dspy
import pytest
from fake_provider import install_fake_provider

from worldevolver.lm import configure_cache, make_lm
from worldevolver.memory.parsers.alfworld import ALFWorldParser
from worldevolver.programs import Query, WorldModelConfig
from worldevolver.programs.methods import build_world_model
from worldevolver.signatures.adapters import (
    COMPLETION_INSTRUCTION,
    CompletionAdapter,
    PaperTemplateAdapter,
    render_completion_prompt,
    render_demo_block,
)
from worldevolver.signatures.world_model import WorldEvolverWorldModel, ZeroShotWorldModel

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from record_demo_snapshots import DEMOS, QUERY, render_cases  # noqa: E402

SNAPSHOTS = Path(__file__).parent / "fixtures" / "dspy_demos" / "prompts.json"
ZS_INPUTS = {k: v for k, v in QUERY.items() if k in ZeroShotWorldModel.input_fields}
WE_INPUTS = {k: v for k, v in QUERY.items() if k in WorldEvolverWorldModel.input_fields}


def test_prompts_with_demos_match_the_snapshots():
    assert render_cases() == json.loads(SNAPSHOTS.read_text())


def test_completion_demos_are_cards_before_the_goal_and_the_query():
    (message,) = CompletionAdapter().format(WorldEvolverWorldModel, DEMOS, WE_INPUTS)
    text = message["content"]
    demo = "Current state: You arrive at microwave 1. The microwave 1 is closed.\nAction: open microwave 1\nNext state:"
    assert demo in text
    assert text.index(demo) < text.index("Task goal:") < text.index("## Frame Axioms") < text.rindex("Current state:")
    assert text.endswith("Action: open fridge 1\nNext state:")


def test_paper_demos_are_retrieval_cards_at_the_top_of_the_system_message():
    system, user = PaperTemplateAdapter().format(WorldEvolverWorldModel, DEMOS, WE_INPUTS)
    assert system["content"].startswith("## Example transitions\nTransition 1:\n  State: You arrive at sinkbasin 1.")
    assert "  Observation: You pick up the mug 2 from the sinkbasin 1." in system["content"]
    assert "mug 2" not in user["content"] and user["content"].startswith("Task goal:")


def test_no_demos_gives_the_uncompiled_prompt():
    assert CompletionAdapter().format(ZeroShotWorldModel, [], ZS_INPUTS) == [
        {"role": "user", "content": render_completion_prompt(ZS_INPUTS)}]
    text = render_completion_prompt(ZS_INPUTS)
    assert text.startswith(COMPLETION_INSTRUCTION.format(env_name="ALFWorld") + "\nTask goal: put a clean mug")
    paper = PaperTemplateAdapter().format(ZeroShotWorldModel, [], ZS_INPUTS)
    assert "Example transitions" not in paper[0]["content"]
    assert paper[0]["content"].startswith("You are a world model for the ALFWorld environment.")


def test_incomplete_demos_are_skipped():
    demos = [{"observation": "o", "action": "a"}, {"observation": "o", "action": "", "next_observation": "n"},
             {"observation": "s", "action": "look", "next_observation": "Prediction: You see a room."}]
    assert render_demo_block(demos, "completion") == "Current state: s\nAction: look\nNext state: You see a room."
    assert render_demo_block(demos[:2], "paper") == ""


def test_an_optimized_instruction_replaces_the_completion_instruction_line():
    rewritten = ZeroShotWorldModel.with_instructions("Predict the {env_name} text exactly.")
    (message,) = CompletionAdapter().format(rewritten, [], ZS_INPUTS)
    assert message["content"].startswith("Predict the ALFWorld text exactly.\nTask goal:")
    assert COMPLETION_INSTRUCTION.format(env_name="ALFWorld") not in message["content"]


def test_other_signatures_get_demos_as_turns():
    from worldevolver.signatures.memory_ops import ExtractPreservationRules as Critic

    demo = {"env": "ALFWorld", "mismatches": "m1", "rules": [{"key": "open.no_effect"}]}
    messages = PaperTemplateAdapter().format(Critic, [demo], {"env": "ALFWorld", "mismatches": "m2"})
    assert [m["role"] for m in messages] == ["system", "user", "assistant", "user"]
    assert json.loads(messages[2]["content"]) == [{"key": "open.no_effect"}]


@pytest.fixture
def lm(tmp_path):
    configure_cache("live", tmp_path)
    return make_lm("fake/model")


def build(method: str, lm, layout: str):
    config = WorldModelConfig(env_name="ALFWorld", layout=layout)
    return build_world_model(method, lm, config, preset="fast", parser=ALFWorldParser)


QUERY_OBJ = Query(goal="put a clean mug in coffeemachine.", observation="You arrive at fridge 1.",
                  action="open fridge 1", trajectory_id="t", step=0)


@pytest.mark.parametrize("layout", ["completion", "paper"])
def test_a_compiled_world_model_sends_its_demos(lm, layout):
    provider = install_fake_provider("fake", "You open the fridge 1.")
    wm = build("worldevolver", lm, layout)
    compiled = dspy.LabeledFewShot(k=2).compile(wm, trainset=DEMOS)
    assert len(compiled.predictor.demos) == 2
    foresight = compiled(QUERY_OBJ)
    assert not foresight.failed and foresight.prediction == "You open the fridge 1."
    sent = "\n".join(m["content"] for m in provider.last_messages)
    assert "take mug 2 from sinkbasin 1" in sent and "open microwave 1" in sent


@pytest.mark.parametrize(("layout", "reply"), [
    ("chat", "[[ ## next_observation ## ]]\nYou open the fridge 1.\n\n[[ ## completed ## ]]"),
    ("json", '{"next_observation": "You open the fridge 1."}'),
])
def test_dspy_chat_and_json_adapters_keep_working_with_demos(lm, layout, reply):
    provider = install_fake_provider("fake", reply)
    wm = build("zero-shot", lm, layout)
    wm.predictor.demos = list(DEMOS)
    foresight = wm(QUERY_OBJ)
    assert not foresight.failed and foresight.prediction == "You open the fridge 1."
    assert any("open microwave 1" in m["content"] for m in provider.last_messages)


def test_lenient_chat_adapter_takes_a_markerless_reply_as_the_missing_field():
    from worldevolver.signatures.adapters import LenientChatAdapter

    class Propose(dspy.Signature):
        """Propose an instruction."""

        task: str = dspy.InputField()
        notes: str = dspy.OutputField()
        proposed_instruction: str = dspy.OutputField()

    adapter = LenientChatAdapter()
    assert adapter.parse(Propose, "Predict the text.") == {"notes": "", "proposed_instruction": "Predict the text."}
    marked = "[[ ## notes ## ]]\nshort\n\n[[ ## proposed_instruction ## ]]\nBe exact.\n\n[[ ## completed ## ]]"
    assert adapter.parse(Propose, marked) == {"notes": "short", "proposed_instruction": "Be exact."}
    partial = adapter.parse(Propose, "[[ ## notes ## ]]\nonly notes")
    assert partial == {"notes": "only notes", "proposed_instruction": "only notes"}
