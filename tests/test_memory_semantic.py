"""Semantic memory M_S: batching, merge by key, evidence arithmetic, rendering, failures."""

from __future__ import annotations

import json

import pytest

from worldevolver.memory.semantic import (
    RULES_HEADER,
    Mismatch,
    RuleProposal,
    SemanticMemory,
    normalize_key,
)
from worldevolver.memory.store import MemoryFileError
from worldevolver.text import approx_tokens


def mm(i: int = 0) -> Mismatch:
    return Mismatch(state=f"s{i}", action=f"a{i}", prediction=f"p{i}", gold_next=f"g{i}")


class ScriptedCritic:
    """Returns the scripted outputs in order and records every call."""

    def __init__(self, *outputs):
        self.outputs = list(outputs)
        self.calls: list[tuple[str, list[Mismatch]]] = []

    def __call__(self, env, mismatches):
        self.calls.append((env, mismatches))
        out = self.outputs.pop(0)
        if isinstance(out, Exception):
            raise out
        return out


def test_batch_of_k_ms_triggers_critic_once():
    critic = ScriptedCritic([RuleProposal(key="a.b", text="A stays.")], [RuleProposal(key="c", text="C.")])
    mem = SemanticMemory(critic, env="alfworld", k_ms=3)
    assert not mem.add_mismatch(mm(0)).ran
    assert not mem.add_mismatch(mm(1)).ran
    assert len(critic.calls) == 0 and len(mem.pending) == 2
    out = mem.add_mismatch(mm(2))
    assert out.ran and out.created == ["a.b"] and out.updated == [] and out.error is None
    assert critic.calls == [("alfworld", [mm(0), mm(1), mm(2)])]
    assert mem.pending == [] and mem.n_critic_calls == 1
    assert mem.get("a.b").source_mismatches == [mm(0), mm(1), mm(2)]
    for i in range(3, 6):
        mem.add_mismatch(mm(i))
    assert len(critic.calls) == 2


def test_evidence_arithmetic_shown_rules_only():
    critic = ScriptedCritic([RuleProposal(key="r1", text="one"), RuleProposal(key="r2", text="two"),
                             RuleProposal(key="r3", text="three")])
    mem = SemanticMemory(critic)
    mem.add_mismatch(mm())
    assert mem.credit(["r1", "r2"], matched=True) == 2
    assert mem.get("r1").evidence == 1.5 and mem.get("r2").evidence == 1.5 and mem.get("r3").evidence == 1.0
    mem.credit(["r1", "r2", "r3", "unknown"], matched=False)  # |shown| = 4 -> -0.25 each
    assert mem.get("r1").evidence == pytest.approx(1.25) and mem.get("r3").evidence == pytest.approx(0.75)
    assert mem.get("r1").n_support == 1 and mem.get("r1").n_contradict == 1
    assert mem.credit([], matched=True) == 0


def test_hidden_rule_only_returns_by_same_key():
    critic = ScriptedCritic([RuleProposal(key="r1", text="first text")],
                            [RuleProposal(key="R1", text="second text")],
                            [RuleProposal(key="r1", text="third")])
    mem = SemanticMemory(critic)
    mem.add_mismatch(mm(0))
    mem.credit(["r1"], matched=False)
    assert mem.get("r1").evidence == 0.0 and not mem.get("r1").visible
    assert mem.render().keys == [] and mem.render().text == ""
    out = mem.add_mismatch(mm(1))
    assert out.updated == ["r1"] and out.created == []
    rule = mem.get("r1")
    assert rule.evidence == 1.0 and rule.text == "first text" and rule.n_emitted == 2
    mem.credit(["r1"], matched=True)
    mem.add_mismatch(mm(2))  # visible rule re-emitted: evidence is not reset
    assert mem.get("r1").evidence == 2.0 and mem.get("r1").n_emitted == 3


def test_render_order_format_and_budget():
    critic = ScriptedCritic([RuleProposal(key="b", text="Rule b."), RuleProposal(key="a", text="Rule a.")],
                            [RuleProposal(key="c", text="Rule c has many more words than the others.")])
    mem = SemanticMemory(critic)
    mem.add_mismatch(mm(0), step=5)
    mem.add_mismatch(mm(1), step=9)
    # a, b, c all at 1.0: c is most recent; a before b by key.
    shown = mem.render()
    assert shown.keys == ["c", "a", "b"]
    assert shown.text == (f"{RULES_HEADER}\n"
                          "Rule 1: Rule c has many more words than the others. (evidence 1.00)\n"
                          "Rule 2: Rule a. (evidence 1.00)\n"
                          "Rule 3: Rule b. (evidence 1.00)")
    mem.credit(["b"], matched=True, step=10)
    assert mem.render().keys[0] == "b" and "Rule 1: Rule b. (evidence 2.00)" in mem.render().text
    # budget: header (6 words -> 8 tokens) + "Rule 1: Rule b. (evidence 2.00)" (6 words -> 8) = 16
    assert mem.render(token_budget=16).keys == ["b"]
    assert mem.render(token_budget=15).keys == []
    budgeted = SemanticMemory(ScriptedCritic([RuleProposal(key="b", text="Rule b."),
                                              RuleProposal(key="c", text="Rule c has more words.")]),
                              token_budget=16)  # the constructor's budget is the default
    budgeted.add_mismatch(mm(0))
    assert budgeted.render().keys == ["b"] and budgeted.render(token_budget=100).keys == ["b", "c"]
    words = SemanticMemory(critic, count_tokens=lambda s: len(s.split()))
    assert words.count_tokens("a b c") == 3


def test_stable_order_renders_creation_order_without_scores_and_ignores_credit():
    critic = ScriptedCritic([RuleProposal(key="b", text="Rule b."), RuleProposal(key="a", text="Rule a.")],
                            [RuleProposal(key="c", text="Rule c.")])
    mem = SemanticMemory(critic)
    mem.add_mismatch(mm(0), step=5)
    before = mem.render(order="stable")
    assert before.text == f"{RULES_HEADER}\nRule 1: Rule b.\nRule 2: Rule a."
    mem.credit(["a"], matched=True, step=6)
    mem.credit(["a", "b"], matched=False, step=6)  # a 1.5, b 0.5
    assert mem.render(order="stable").text == before.text  # scores moved, the block did not
    assert mem.render().keys == ["a", "b"]  # ranked: a now leads
    mem.add_mismatch(mm(1), step=7)
    after = mem.render(order="stable")
    assert after.keys == ["b", "a", "c"] and after.text.startswith(before.text)  # a new rule only appends
    mem.credit(["b"], matched=False, step=8)  # b hidden (evidence <= 0)
    assert mem.render(order="stable").keys == ["a", "c"]
    with pytest.raises(ValueError, match="ranked or stable"):
        mem.render(order="random")
    assert approx_tokens("one two three") == 4


def test_critic_failures_leave_memory_intact():
    good = [RuleProposal(key="keep", text="kept")]
    critic = ScriptedCritic(good, RuntimeError("boom"), "not a list", [RuleProposal(key="", text="x")],
                            [RuleProposal(key="blank", text=" \n ")], [],
                            [RuleProposal(key="New Key", text="  spaced   text "),
                             RuleProposal(key="bad/key", text="y"), RuleProposal(key="empty", text="")])
    mem = SemanticMemory(critic)
    mem.add_mismatch(mm(0))
    before = mem.rules
    for i in range(1, 5):
        out = mem.add_mismatch(mm(i))
        assert out.ran and out.error and not out.created and not out.updated
        assert mem.rules == before
    assert mem.n_critic_failures == 4 and mem.pending == []
    out = mem.add_mismatch(mm(5))  # "[]": the paper's "no reusable rule" answer, not a failure
    assert out.ran and out.error is None and not out.created and not out.updated and mem.rules == before
    assert mem.n_critic_failures == 4
    out = mem.add_mismatch(mm(6))  # partially valid output: valid items applied
    assert out.created == ["new_key"] and mem.get("new_key").text == "spaced text" and out.error is None
    assert mem.n_critic_failures == 4 and len(mem) == 2


def test_critic_error_messages():
    critic = ScriptedCritic(RuntimeError("boom"), [RuleProposal(key="bad/key", text="y")])
    mem = SemanticMemory(critic)
    assert mem.add_mismatch(mm(0)).error == "RuntimeError: boom"
    assert mem.add_mismatch(mm(1)).error == "ValueError: critic produced no valid rule"


def test_no_critic_counts_failure():
    mem = SemanticMemory(None)
    assert mem.add_mismatch(mm()).error == "no critic configured"
    assert len(mem) == 0 and mem.n_critic_failures == 1


@pytest.mark.parametrize(("raw", "key"), [("Frame.Open Door", "frame.open_door"), ("a..b.", "a.b"),
                                          ("  fridge-state ", "fridge_state"), ("x_1.y", "x_1.y")])
def test_normalize_key(raw, key):
    assert normalize_key(raw) == key


@pytest.mark.parametrize("raw", ["", "  ", "...", "bad/key", "ü", None])
def test_normalize_key_rejects(raw):
    with pytest.raises(ValueError):
        normalize_key(raw)


def test_k_ms_validated():
    with pytest.raises(ValueError):
        SemanticMemory(k_ms=0)


def test_save_load_round_trip(tmp_path):
    critic = ScriptedCritic([RuleProposal(key="r.one", text="one")])
    mem = SemanticMemory(critic, env="scienceworld", k_ms=2)
    mem.add_mismatch(mm(0))
    mem.add_mismatch(mm(1))
    mem.credit(["r.one"], matched=True)
    mem.add_mismatch(mm(2))
    path = mem.save(tmp_path / "m_s.json")
    text = path.read_text()
    assert '\n  "payload": {' in text and '"r.one"' in text
    loaded = SemanticMemory.load(path, critic=critic)
    assert loaded.rules == mem.rules and loaded.pending == [mm(2)]
    assert (loaded.env, loaded.k_ms, loaded.clock, loaded.n_critic_calls) == ("scienceworld", 2, mem.clock, 1)
    assert loaded.render() == mem.render()


def test_load_corrupt_file(tmp_path):
    p = tmp_path / "rules.json"
    p.write_text(json.dumps({"format": "worldevolver.semantic", "version": 99, "payload": {}}))
    with pytest.raises(MemoryFileError, match="rules.json.*version 99"):
        SemanticMemory.load(p)
    p.write_text("")
    with pytest.raises(MemoryFileError, match="rules.json"):
        SemanticMemory.load(p)


def test_credit_then_queue_mismatch_as_the_world_model_does():
    from worldevolver.memory.parsers.alfworld import ALFWorldParser

    g = ALFWorldParser()
    critic = ScriptedCritic([RuleProposal(key="r1", text="one")], [RuleProposal(key="r2", text="two")])
    mem = SemanticMemory(critic)
    mem.add_mismatch(mm(0))
    shown = mem.render().keys
    pred, gold = "Nothing happens.", "You arrive at safe 1. The safe 1 is closed."
    case = Mismatch(state="s", action="go to safe 1", prediction=pred, gold_next=gold)
    matched = g.factorize(pred) == g.factorize(gold)
    assert not matched
    mem.credit(shown, matched)
    out = mem.add_mismatch(case)
    assert out.created == ["r2"] and mem.get("r1").evidence == 0.0
    assert critic.calls[-1][1] == [case]
    assert mem.credit(["r2"], matched=True) == 1 and mem.get("r2").evidence == 2.0
    assert len(critic.calls) == 2 and mem.pending == []
