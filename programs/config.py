"""What the command line reads of the programs without importing DSPy: the world model's typed config,
the presets that fill it, and the agents' names.

Presets (measured side by side in ``docs/results.md``):

* ``paper``: the paper's prompt layout, the LLM factorizer g and the LLM rule critic on the
  world model's backbone.
* ``fast``: the environment's deterministic template parser as g, the deterministic
  :class:`~worldevolver.programs.memory_programs.TripleDiffCritic`, the completion layout on the
  embedded base model (the paper layout elsewhere), and retrieved cards whose state is cut to
  :data:`FAST_CARD_STATE_WORDS` words (the next observation stays whole); an environment's own
  fast settings (k_ME, rules order, card words, memo agreement) come in through
  :func:`preset_config`'s ``fast_defaults``. No LLM call besides the prediction itself.
* ``auto`` (the default of ``predict`` and ``plan``): ``fast`` on the embedded base model
  (``local/…``), ``paper`` on every other backbone (:func:`resolve_preset`, the one place that decides).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from worldevolver.lm.local_name import is_local_model

AGENT_NAMES: tuple[str, ...] = ("expert", "react", "reflact")
"""The registered agents, sorted (the keys of :data:`worldevolver.programs.agents.AGENTS`)."""
Layout = Literal["paper", "completion", "chat", "json"]


def is_local(lm: Any) -> bool:
    """True for the embedded model (``local/…``): ``lm`` is a ``dspy.LM``, an ``LMConfig`` or a model string."""
    return is_local_model(lm)


class WorldModelConfig(BaseModel):
    """Hyperparameters of a world-model program (each default written once, here)."""

    model_config = ConfigDict(extra="forbid")

    env_name: str = Field("", description="environment name shown in prompts (the runner sets the env's own)")
    k_episodic: int = Field(5, ge=0, description="k_ME, retrieved transitions per prediction (paper: 5)")
    k_semantic: int = Field(1, ge=1, description="k_MS, mismatches per critic batch (paper: 1)")
    tau: float | None = Field(None, description="selective-foresight threshold; none: always visible")
    layout: Layout = Field("paper", description="prompt layout (paper templates or the base-model completion form)")
    history_turns: int = Field(0, ge=0, description="h, past (observation, action) turns shown (paper: 0)")
    history_token_budget: int = Field(600, description="token cap of that history, oldest dropped first")
    rules_token_budget: int | None = Field(400, description="token cap of the rules block (none: every visible rule)")
    rules_overflow: Literal["skip", "stop"] = Field(
        "skip", description="a rule that does not fit the cap: skip it and try the next (the authors' code) or stop")
    rules_order: Literal["ranked", "stable"] = Field(
        "ranked", description="rules by evidence with their scores (the paper), or in creation order without "
                              "scores (stable: the block changes only when a rule appears or hides)")
    retrieved_token_budget: int | None = Field(
        1500, description="token cap of the retrieved cards, lowest-ranked dropped first (none: all k_ME)")
    token_counter: Literal["approx", "backbone"] = Field(
        "approx", description="how budgets count: words x 1.3, or the backbone's tokenizer (worldevolver.lm.tokens)")
    paragraph_stop: bool = Field(True, description="paper layout: stop a prediction at the first blank line")
    card_state_words: int | None = Field(
        None, ge=0, description="words kept of each retrieved card's state (none: the whole state)")
    card_observation_words: int | None = Field(
        None, ge=0, description="words kept of each retrieved card's next observation (none: the whole reply)")
    memo_min_agree: int = Field(
        2, ge=1, description="worldevolver-memo: exact-action records that must agree to answer from memory")
    max_tokens: int = Field(160, ge=1, description="completion budget of one prediction")
    fallback_samples: int = Field(
        2, ge=0, description="samples for agreement confidence when the backend returns no log-probs")
    fallback_temperature: float = Field(0.7, description="their temperature")



Preset = Literal["paper", "fast"]
PresetChoice = Literal["auto", "paper", "fast"]
PRESETS: tuple[str, ...] = ("paper", "fast")
PRESET_CHOICES: tuple[str, ...] = ("auto", *PRESETS)
FAST_CARD_STATE_WORDS = 12
"""Words kept of a retrieved card's state under ``fast`` where the environment's own fast settings
(``EnvSpec.fast_preset``, passed to :func:`preset_config`) name none."""



def resolve_preset(preset: str, model: Any) -> Preset:
    """The preset ``preset`` stands for on backbone ``model`` (a model string or a ``dspy.LM``).

    ``auto`` is ``fast`` on the embedded base model (``local/…``: too small for the LLM factorizer and
    critic, and a base model, so the completion layout) and ``paper`` on every other backbone;
    ``fast`` and ``paper`` stand for themselves.

    Raises:
        ValueError: an unknown preset.
    """
    if preset not in PRESET_CHOICES:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESET_CHOICES)}")
    if preset != "auto":
        return preset  # type: ignore[return-value]
    name = model if isinstance(model, str) else str(getattr(model, "model", "") or "")
    return "fast" if is_local(name) else "paper"


def preset_line(preset: str, model: str) -> str | None:
    """The one line a runner prints at start when ``preset`` is ``auto`` (None otherwise)."""
    if preset != "auto":
        return None
    return f"preset auto -> {resolve_preset(preset, model)} (backbone {model})"


PRESET_BUDGETS: dict[str, dict[str, Any]] = {
    # The paper states no budget: the paper preset comes as close as a 32k-context backbone allows
    # (every shipped target fits 512 tokens; all k_ME cards and all visible rules shown; tokens
    # counted by the backbone's tokenizer). fast keeps this project's earlier budgets.
    "paper": {"max_tokens": 512, "retrieved_token_budget": None, "rules_token_budget": None,
              "token_counter": "backbone", "agent_max_tokens": 512, "history_token_budget": 24_000},
    "fast": {"max_tokens": 160, "retrieved_token_budget": 1500, "rules_token_budget": 400,
             "token_counter": "approx", "agent_max_tokens": 128, "history_token_budget": 2000},
}
"""Budget defaults per preset (world model: ``max_tokens``, the card and rule caps, the token counter;
agent: ``agent_max_tokens`` and ``history_token_budget``), documented in ``docs/protocol.md``."""
WM_BUDGETS = ("max_tokens", "retrieved_token_budget", "rules_token_budget", "token_counter")


def preset_config(config: WorldModelConfig, preset: str, lm: Any,
                  fast_defaults: Mapping[str, Any] | None = None) -> WorldModelConfig:
    """``config`` with the preset's values for the fields the caller did not set explicitly.

    Args:
        fast_defaults: the environment's own ``fast`` settings (its ``EnvSpec.fast_preset``), over the preset's.
    """
    preset = resolve_preset(preset, lm)
    fast = preset == "fast"
    defaults = {"layout": "completion" if fast and is_local(lm) else "paper",
                "card_state_words": FAST_CARD_STATE_WORDS if fast else None,
                **{k: PRESET_BUDGETS[preset][k] for k in WM_BUDGETS}}
    if fast:
        defaults.update(fast_defaults or {})
    return config.model_copy(update={k: v for k, v in defaults.items() if k not in config.model_fields_set})
