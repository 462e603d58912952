"""A failed factorizer g is 'unknown', not a match: normalised string comparison decides, and it is counted."""

from __future__ import annotations

from worldevolver.evals.runs.records import TransitionRecord
from worldevolver.evals.scoring.summary import summarize
from worldevolver.memory.factorizers import CallableFactorizer, compare_factorized
from worldevolver.memory.parsers.alfworld import ALFWorldParser
from worldevolver.memory.semantic import Mismatch, RuleProposal, SemanticMemory
from worldevolver.programs.base import Foresight, Grounding, Query, UpdateReport
from worldevolver.programs.config import WorldModelConfig
from worldevolver.programs.grounding import RuleGrounder


def failing(_: str):
    raise RuntimeError("the model returned prose")


def test_failed_g_falls_back_to_normalised_strings():
    g = CallableFactorizer(failing)
    assert compare_factorized(g, "Prediction: You open  the fridge 1.", "you open the fridge 1.") == (True, True)
    assert compare_factorized(g, "You open the fridge 1.", "Nothing happens.") == (False, True)


def test_empty_reply_for_real_text_is_unknown_but_blank_text_is_not():
    g = CallableFactorizer(lambda text: [])
    assert compare_factorized(g, "The fridge is open.", "The fridge is closed.") == (False, True)
    assert g.factorize_checked("   ") == frozenset()


def test_working_g_and_template_parsers_compare_triples():
    g = CallableFactorizer(lambda text: [["fridge 1", "is", "open" if "open" in text else "closed"]])
    assert compare_factorized(g, "The fridge 1 is open.", "You see the fridge 1, it is open.") == (True, False)
    parser = ALFWorldParser()
    assert compare_factorized(parser, "Nothing happens.", "Nothing happens.") == (True, False)


def test_rule_grounder_credits_against_and_sends_mismatch_when_g_fails():
    seen: list[list[Mismatch]] = []

    def critic(env, batch):
        seen.append(batch)
        return [] if len(seen) > 1 else [RuleProposal(key="open.location", text="Opening does not move objects.")]

    memory = SemanticMemory(critic=critic, env="ALFWorld")
    memory.add_mismatch(Mismatch(state="s", action="look", prediction="p", gold_next="g"))  # creates one rule
    key = memory.rules[0].key
    grounder = RuleGrounder(memory, CallableFactorizer(failing), WorldModelConfig())
    query = Query(observation="You are in a room.", action="open fridge 1")
    shown = Foresight(method="x", prediction="You open the fridge 1.", grounding=Grounding(rule_keys=[key]))
    report = grounder.learn(query, shown, "The fridge 1 is locked.")
    assert report.factorization_failed and report.mismatch and report.critic_ran
    assert memory.get(key).evidence == 0.0 and memory.get(key).n_contradict == 1
    assert len(seen) == 2 and seen[1][0].gold_next == "The fridge 1 is locked."
    same = grounder.learn(query, shown, "you open the  fridge 1.")
    assert same.factorization_failed and same.mismatch is False


def test_summary_counts_factorization_failures():
    rows = [TransitionRecord(index=i, trajectory_id="t", step=i, action="look", next_observation="a",
                             foresight=Foresight(method="m", prediction="a"), exact_match=True, token_f1=1.0,
                             update=UpdateReport(factorization_failed=i < 2)) for i in range(3)]
    summary = summarize(rows, run={"config": {}, "method": "m", "model": "x", "env": "alfworld", "preset": "paper"})
    assert summary.memory.factorization_failures == 2
