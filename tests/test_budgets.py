"""Budgets: one typed field and flag each, paper-preset defaults, counted hits, over-long rules skipped."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fake_provider import install_fake_provider

from worldevolver.cli import build_parser
from worldevolver.evals.plan.config import PlanConfig
from worldevolver.evals.predict.config import PredictConfig
from worldevolver.evals.predict.run import PredictRun
from worldevolver.evals.runs.records import read_jsonl
from worldevolver.lm.tokens import token_counter
from worldevolver.memory.episodic import EpisodicMemory, Provenance, Transition
from worldevolver.memory.semantic import Mismatch, RuleProposal, SemanticMemory
from worldevolver.options import model_from_args
from worldevolver.programs.agents import AgentView, Turn, fit_trajectory
from worldevolver.programs.base import BUDGETS, Query
from worldevolver.programs.config import WorldModelConfig
from worldevolver.programs.grounding import EpisodicGrounder, fit_cards, fit_history
from worldevolver.text import approx_tokens

DATA = Path(__file__).parent / "fixtures" / "alfworld_small.json"


def parse(command: str, argv: list[str]):
    return build_parser().parse_args([command, *argv])


def test_fast_keeps_the_old_budgets_and_paper_comes_close_to_the_paper():
    fast = PredictConfig(data="d", env="alfworld", preset="fast")
    assert (fast.max_tokens, fast.retrieved_token_budget, fast.rules_token_budget, fast.token_counter) == (
        160, 1500, 400, "approx")
    paper = PredictConfig(data="d", env="alfworld", model="openai/gpt-4o-mini")  # auto -> paper
    assert (paper.max_tokens, paper.retrieved_token_budget, paper.rules_token_budget, paper.token_counter) == (
        512, 0, 0, "backbone")
    assert paper.world_model_settings()["retrieved_token_budget"] is None  # 0: no cap
    plan = PlanConfig(env="alfworld", model="openai/gpt-4o-mini")
    assert (plan.wm_max_tokens, plan.agent_max_tokens, plan.history_token_budget) == (512, 512, 24_000)
    plan_fast = PlanConfig(env="alfworld")
    assert (plan_fast.wm_max_tokens, plan_fast.agent_max_tokens, plan_fast.history_token_budget) == (160, 128, 2000)


def test_every_budget_is_a_flag():
    args = parse("predict", ["--data", "d", "--env", "alfworld", "--max-tokens", "300", "--retrieved-token-budget",
                             "0", "--rules-token-budget", "50", "--rules-overflow", "stop", "--token-counter",
                             "backbone", "--no-paragraph-stop"])
    config = model_from_args(PredictConfig, args)
    assert (config.max_tokens, config.retrieved_token_budget, config.rules_token_budget) == (300, 0, 50)
    assert (config.rules_overflow, config.token_counter, config.paragraph_stop) == ("stop", "backbone", False)
    args = parse("plan", ["--env", "alfworld", "--max-tokens", "64", "--wm-max-tokens", "99",
                          "--history-token-budget", "0", "--retrieved-token-budget", "10"])
    config = model_from_args(PlanConfig, args)
    assert (config.agent_max_tokens, config.wm_max_tokens, config.history_token_budget) == (64, 99, 0)
    assert config.retrieved_token_budget == 10


def test_rules_over_the_cap_are_skipped_not_ending_the_list():
    memory = SemanticMemory(critic=lambda env, batch: [
        RuleProposal(key="a.short", text="Looking changes nothing."),
        RuleProposal(key="b.long", text=" ".join(["word"] * 80)),
        RuleProposal(key="c.short", text="Examining does not move it.")])
    memory.add_mismatch(Mismatch(state="s", action="look", prediction="p", gold_next="g"))
    memory.credit(["a.short"], True)  # rank: a.short first, then b.long, c.short (recency, key)
    budget = approx_tokens("## Frame Axioms and Persistence Rules") + 30
    skip = memory.render(token_budget=budget)
    assert skip.keys == ["a.short", "c.short"] and skip.skipped == 1
    stop = memory.render(token_budget=budget, overflow="stop")
    assert stop.keys == ["a.short"] and stop.skipped == 2
    assert memory.render().skipped == 0 and len(memory.render().keys) == 3


def test_card_and_history_caps_report_their_hits():
    cards = [("s" * 5, "a", "o " * 50)] * 3
    assert len(fit_cards(cards, None)) == 3 and len(fit_cards(cards, 80)) == 1
    memory = EpisodicMemory()
    for i in range(3):
        memory.add(Transition(observation="room", action="open fridge 1", next_observation="It is open. " * 40,
                              provenance=Provenance(trajectory_id="t", step=i)))
    query = Query(observation="room", action="open fridge 1")
    _, capped = EpisodicGrounder(memory, WorldModelConfig(retrieved_token_budget=100)).context(query)
    _, free = EpisodicGrounder(memory, WorldModelConfig(retrieved_token_budget=None)).context(query)
    assert capped.budget_hits == ["retrieved_token_budget"] and len(capped.retrieved) == 1
    assert free.budget_hits == [] and len(free.retrieved) == 3
    history = [(f"obs {i} " * 20, f"act {i}") for i in range(5)]
    assert fit_history(history, 5, 60)[1] and not fit_history(history, 5, None)[1]
    view = AgentView(env="x", goal="g", initial_observation="o",
                     turns=[Turn(action=f"a{i}", observation="word " * 100) for i in range(5)])
    assert fit_trajectory(view, None, 300)[1] == 3 and fit_trajectory(view, None, 10**9)[1] == 0


def test_backbone_token_counter_is_not_the_word_approximation():
    count = token_counter("openai/gpt-4o-mini", "backbone")
    text = "You arrive at countertop 1. On the countertop 1, you see a butterknife 2."
    assert count(text) > 0 and count(text) != approx_tokens(text)
    assert token_counter("x", "approx") is approx_tokens
    with pytest.raises(ValueError):
        token_counter("x", "words")


def test_prediction_budget_hits_are_recorded_and_counted(tmp_path):
    provider = install_fake_provider(reply=lambda messages: " You open the fridge 1 and see nothing.")
    config = PredictConfig(data=str(DATA), env="alfworld", method="zero-shot", model="fake/model", limit=3,
                           max_tokens=4, paragraph_stop=False, out=str(tmp_path / "run"), embedder="none",
                           progress=False)
    summary = PredictRun(config).run().model_dump()
    records, _ = read_jsonl(Path(config.out) / "transitions.jsonl")
    assert all(r.foresight.budget_hits == ["wm_max_tokens"] for r in records)
    assert summary["budget_hits"]["wm_max_tokens"] == 3 and set(summary["budget_hits"]) >= set(BUDGETS)
    assert "stop" not in provider.last_params  # --no-paragraph-stop: no blank-line stop sent
    assert json.loads((Path(config.out) / "summary.json").read_text())["budget_hits"]["retrieved_token_budget"] == 0
