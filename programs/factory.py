"""Build a world-model program by name under a named configuration preset.

Presets (measured side by side; speed targets apply to ``fast``, accuracy comparisons
with the paper to ``paper``):

* ``paper``: the paper's prompt layout (:class:`PaperTemplateAdapter`), the LLM
  factorizer g and the LLM rule critic on the world model's backbone, synchronous updates.
* ``fast``: the deterministic template parser as g, the deterministic
  :class:`TripleDiffCritic`, the completion layout on local base models (the paper
  layout elsewhere), and retrieved cards whose state is cut to its first
  :data:`FAST_CARD_STATE_WORDS` words (the next observation stays whole). No LLM call
  besides the prediction itself.
"""

from __future__ import annotations

from typing import Any, Literal

from worldevolver.memory.episodic import EpisodicMemory
from worldevolver.memory.semantic import SemanticMemory
from worldevolver.programs.base import WorldModelConfig, WorldModelProgram, world_model_class
from worldevolver.programs.memory_programs import LLMFactorizer, RuleCritic, TripleDiffCritic
from worldevolver.programs.world_models import default_factorizer

Preset = Literal["paper", "fast"]
PRESETS: tuple[str, ...] = ("paper", "fast")
ENV_NAMES = {"alfworld": "ALFWorld", "scienceworld": "ScienceWorld"}
# Measured on the first 23 transitions of alfworld-small (episodic, completion layout, embedded model,
# interleaved): full card states 7.13 s/transition, EM 3/23, F1 0.596; states cut to 12 words 4.98 s,
# EM 4/23, F1 0.665 (zero-shot 4.58 s, F1 0.241).
FAST_CARD_STATE_WORDS = 12


def default_layout(preset: str, lm: Any) -> str:
    """``completion`` for local base models in the fast preset, else the paper layout."""
    if preset == "fast" and str(getattr(lm, "model", "")).startswith("local/"):
        return "completion"
    return "paper"


def build_world_model(method: str, lm: Any, *, env: str, preset: Preset = "fast", layout: str | None = None,
                      k_episodic: int = 5, k_semantic: int = 1, tau: float | None = None,
                      history_turns: int = 0, episodic: EpisodicMemory | None = None,
                      semantic: SemanticMemory | None = None, library: Any = None,
                      max_tokens: int = 160, card_state_words: int | None | str = "preset") -> WorldModelProgram:
    """A configured world-model program.

    Args:
        method: a registered name (see :func:`~worldevolver.programs.base.list_world_models`).
        lm: the backbone ``dspy.LM`` (unused by ``retrieval-copy``).
        env: ``alfworld`` or ``scienceworld`` (or a display name).
        preset: ``paper`` or ``fast``.
        layout: overrides the preset's prompt layout.
        library: the RAWM-φ library (required by ``rawm-phi``).
        episodic, semantic: memories to share or resume; fresh ones otherwise.
        card_state_words: words kept of each retrieved card's state; ``"preset"`` picks the preset's
            value (fast: :data:`FAST_CARD_STATE_WORDS`, paper: the whole state).
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    cls = world_model_class(method)
    if card_state_words == "preset":
        card_state_words = FAST_CARD_STATE_WORDS if preset == "fast" else None
    env_name = ENV_NAMES.get(env.lower(), env)
    config = WorldModelConfig(env_name=env_name, k_episodic=k_episodic, k_semantic=k_semantic, tau=tau,
                              layout=layout or default_layout(preset, lm), history_turns=history_turns,
                              max_tokens=max_tokens, card_state_words=card_state_words)
    kwargs: dict[str, Any] = {}
    if "episodic" in cls.__init__.__code__.co_varnames:
        kwargs["episodic"] = episodic if episodic is not None else EpisodicMemory()
    if "semantic" in cls.__init__.__code__.co_varnames:
        if preset == "paper":
            factorizer = LLMFactorizer(lm, env_name).as_factorizer()
            critic: Any = RuleCritic(lm)
        else:
            factorizer = default_factorizer(config)
            critic = TripleDiffCritic(factorizer)
        if semantic is None:
            semantic = SemanticMemory(critic=critic, env=env_name, k_ms=k_semantic)
        else:
            semantic.critic = critic
        kwargs.update(semantic=semantic, factorizer=factorizer)
    if method == "rawm-phi":
        kwargs["library"] = library
    return cls(lm, config, **kwargs)
