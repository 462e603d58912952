"""The fast preset's per-environment settings (``EnvSpec.fast_preset``): where they apply and what wins over them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from worldevolver.cli import main
from worldevolver.evals.assembly.build import world_model
from worldevolver.evals.envs.registry import get_spec, list_envs
from worldevolver.evals.plan.config import PlanConfig
from worldevolver.evals.predict.config import PredictConfig
from worldevolver.programs.config import FAST_CARD_STATE_WORDS, WorldModelConfig

TUNED = ("k_episodic", "rules_order", "card_state_words", "memo_min_agree")
# docs/results.md, "Fast-preset settings on training data": what the selection rule picked per environment
PICKED = {"alfworld": {"k_episodic": 1, "rules_order": "stable", "card_state_words": 6, "memo_min_agree": 1},
          "scienceworld": {"k_episodic": 5, "rules_order": "ranked", "card_state_words": 6, "memo_min_agree": 1},
          "textworld": {"k_episodic": 1, "rules_order": "stable", "card_state_words": 12, "memo_min_agree": 1}}


@pytest.mark.parametrize("env", list_envs())
def test_each_environments_fast_settings_are_world_model_config_fields(env):
    settings = get_spec(env).fast_preset
    assert set(settings) <= set(WorldModelConfig.model_fields)
    WorldModelConfig(**settings)  # valid values


@pytest.mark.parametrize("env", sorted(PICKED))
def test_a_fast_run_config_resolves_the_environments_settings(env):
    config = PredictConfig(data="x.json", env=env)  # the embedded model: auto is fast
    assert config.preset == "fast"
    assert {name: getattr(config, name) for name in TUNED} == PICKED[env]
    assert {name: getattr(config.world_model_config(), name) for name in TUNED} == PICKED[env]
    plan = PlanConfig(env=env, agent="react", world_model="worldevolver")
    assert {name: getattr(plan, name) for name in TUNED} == PICKED[env]


def test_an_explicit_option_wins_and_the_paper_preset_keeps_the_papers_settings():
    config = PredictConfig(data="x.json", env="alfworld", k_episodic=5, rules_order="ranked")
    assert (config.k_episodic, config.rules_order, config.card_state_words) == (5, "ranked", 6)
    paper = PredictConfig(data="x.json", env="alfworld", preset="paper")
    assert (paper.k_episodic, paper.rules_order, paper.card_state_words, paper.memo_min_agree) == (5, "ranked", None, 2)


def test_an_unknown_environment_is_one_validation_error():
    with pytest.raises(ValueError, match="unknown environment 'nowhere'; registered: alfworld"):
        PredictConfig(data="x.json", env="nowhere")


def test_the_python_face_applies_the_environments_fast_settings():
    fast = world_model("worldevolver", None, env="alfworld", preset="fast")
    assert {name: getattr(fast.config, name) for name in TUNED} == PICKED["alfworld"]
    explicit = world_model("worldevolver", None, env="alfworld", preset="fast", k_episodic=3, card_state_words=9)
    assert (explicit.config.k_episodic, explicit.config.card_state_words) == (3, 9)
    assert world_model("worldevolver", None, env="textworld", preset="fast").config.card_state_words == \
        FAST_CARD_STATE_WORDS
    paper = world_model("worldevolver", None, env="alfworld", preset="paper")
    assert (paper.config.k_episodic, paper.config.rules_order, paper.config.card_state_words) == (5, "ranked", None)


def test_a_grid_over_two_environments_gives_each_chain_its_own_environments_settings(tmp_path):
    out = tmp_path / "t2"
    assert main(["table2", "--env", "alfworld,scienceworld", "--orders", "0", "--methods", "retrieval-copy",
                 "--limit", "2", "--embedder", "none", "--progress", "none", "--out", str(out)]) == 0
    configs = {}
    for summary in Path(out).glob("chains/*/summary.json"):
        config = json.loads(summary.read_text())["config"]
        configs[config["env"]] = config
    assert set(configs) == {"alfworld", "scienceworld"}
    for env, config in configs.items():  # the paper's main k_ME; the rest the chain's own environment's
        assert config["k_episodic"] == 5
        assert {k: config[k] for k in TUNED if k != "k_episodic"} == \
            {k: v for k, v in PICKED[env].items() if k != "k_episodic"}
