"""Snapshot tests: an accidental change to a faithful paper template or the completion layout fails here.

Re-generate deliberately with ``WORLDEVOLVER_UPDATE_SNAPSHOTS=1 pytest tests/test_prompt_snapshots.py``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from worldevolver.memory.episodic import render_cards
from worldevolver.programs.grounding import render_retrieved
from worldevolver.signatures.adapters import CompletionAdapter, PaperTemplateAdapter
from worldevolver.signatures.memory_ops import ExtractPreservationRules, FactorizeObservation, render_mismatch_batch
from worldevolver.signatures.world_model import WORLD_MODEL_SIGNATURES

SNAPSHOTS = Path(__file__).parent / "snapshots"
RULES = "## Frame Axioms and Persistence Rules\nRule 1: Examining an object does not move it. (evidence 1.00)"
CARDS = [("You arrive at fridge 1. The fridge 1 is closed.", "open fridge 1",
          "You open the fridge 1. The fridge 1 is open. In it, you see a apple 1."),
         ("You arrive at cabinet 1. The cabinet 1 is closed.", "open cabinet 1",
          "You open the cabinet 1. The cabinet 1 is open. In it, you see nothing.")]
RETRIEVED = render_cards(CARDS)
INPUTS = {"env_name": "ALFWorld", "task_goal": "put a cool apple in countertop.", "history": "",
          "observation": "You arrive at fridge 2. The fridge 2 is closed.", "action": "open fridge 2",
          "rules": RULES, "retrieved": RETRIEVED}


def render(messages: list[dict]) -> str:
    return "\n".join(f"=== {m['role']} ===\n{m['content']}" for m in messages) + "\n"


def check(name: str, text: str) -> None:
    path = SNAPSHOTS / f"{name}.txt"
    if os.environ.get("WORLDEVOLVER_UPDATE_SNAPSHOTS") == "1":
        path.write_text(text)
    assert path.exists(), f"missing snapshot {path}; run with WORLDEVOLVER_UPDATE_SNAPSHOTS=1"
    assert text == path.read_text(), f"prompt {name} changed; update the snapshot only if that was intended"


@pytest.mark.parametrize("method", sorted(WORLD_MODEL_SIGNATURES))
def test_paper_world_model_templates(method):
    signature = WORLD_MODEL_SIGNATURES[method]
    inputs = {k: v for k, v in INPUTS.items() if k in signature.input_fields}
    check(f"paper_{method}", render(PaperTemplateAdapter().format(signature, [], inputs)))


def test_completion_layout():
    signature = WORLD_MODEL_SIGNATURES["worldevolver"]
    cards = render_retrieved(CARDS, "completion")
    check("completion_worldevolver", render(CompletionAdapter().format(signature, [], {**INPUTS, "retrieved": cards})))


def test_factorizer_and_critic_templates():
    check("paper_factorizer", render(PaperTemplateAdapter().format(
        FactorizeObservation, [], {"env": "ALFWorld", "observation": "The fridge 1 is open."})))
    batch = render_mismatch_batch([("You arrive at fridge 1.", "examine fridge 1", "The apple 1 is gone.",
                                    "The fridge 1 is closed.")])
    check("paper_critic", render(PaperTemplateAdapter().format(
        ExtractPreservationRules, [], {"env": "ALFWorld", "mismatches": batch})))
